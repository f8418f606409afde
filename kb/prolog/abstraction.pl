:- module(abstraction,
    [ interpretation/4,          % +Action, ?TaskType, -Params, -Proof
      interprets_to/2,           % +Action, -Task
      actions_interpret_to/2,    % +Actions, -Tasks
      abstraction/2,             % +Episode, -Result
      action_change/2,           % +Action, -Kind
      task_types/1,              % -TaskTypes
      task_info/2                % +Task, -Info
    ]).
/** <module> Task abstraction: which tasks does a demonstration execute?

By unification and backtracking over the task definitions (tasks.pl), each
demonstrated action is interpreted as the tasks whose pre-, runtime and
postconditions it satisfies (seed, section 4.1.4):

```
?- neem_episode(hang_healingsalve_00, E), abstraction(E, R).
R = candidate([Task1, Task2, ...]) ;       % more on backtracking
```

Task types are tried most specific first (more superclasses first, then by
IRI), so nrp:InsertHoleOntoPeg comes before soma:Placing. Which actions need
a task: an action during which a grasp begins or ends, or a held object's
relations change, *must* be interpreted; one whose changes do not involve
what the hand holds (a touch, an object settling) *may* interpret to
nothing (after its interpretations, if any); one without any change
interprets to nothing. If a must-action has no interpretation, the
demonstration has no consistent interpretation and abstraction/2 says
which action failed, for which task type it got furthest, and which
condition failed there.
*/

:- use_module(query, [subclass_of/2, kb_project/1, with_graph/2]).
:- use_module(neem, [neem_actions/2, has_time_interval/3, has_initial_situation/2, has_runtime_situation/2,
                     has_terminal_situation/2, situation_state/2, object_grasped/3,
                     object_supported/3, objects_touch/3, object_contained/3]).
:- use_module(conditions, [scope_situation/3, diagnosing/3, relation_holds/2]).
:- use_module(tasks, [task_type/1, satisfies_pre/5, satisfies_run/5, satisfies_post/5]).
:- use_module(library(semweb/rdf11), [rdf/3, rdf/4, rdf_list/2]).
:- use_module(library(lists), [member/2, append/2, append/3, nth0/3, nth1/3, last/2]).
:- use_module(library(sort), [predsort/3]).
:- use_module(library(apply), [maplist/3, maplist/4]).
:- use_module(library(pairs), [pairs_values/2]).
:- use_module(library(ordsets), [ord_symdiff/3, ord_union/3]).
:- use_module(library(aggregate), [aggregate_all/3]).
:- use_module(library(error), [existence_error/2]).
:- use_module(library(solution_sequences), [distinct/2]).

:- dynamic task_proof/2.            % task_proof(Task, Proof)

%!  task_types(-TaskTypes) is det.
%
%   The defined task types, most specific first.

task_types(Types) :-
    findall(Key-T, ( task_type(T), specificity(T, D), Key = k(D, T) ), Pairs),
    sort(1, @<, Pairs, Sorted),
    pairs_values(Sorted, Types).

specificity(T, Neg) :-
    aggregate_all(count, ( subclass_of(T, S), S \== T ), D),
    Neg is -D.

%!  interpretation(+Action, ?TaskType, -Params, -Proof) is nondet.
%
%   Action satisfies TaskType's conditions with parameters Params (its
%   fillers, in the order of nrp:taskParameters); Proof lists each
%   condition that held, where. Distinct Type-Params on backtracking, most
%   specific type first.

interpretation(Act, Type, Params, Proof) :-
    task_types(Types),
    member(Type, Types),
    distinct(Type-Params, satisfies_all(Act, Type, Params, Proof)).

satisfies_all(Act, Type, Params, Proof) :-
    satisfies_pre(Act, Type, Params, binding, B1),
    satisfies_run(Act, Type, Params, binding, B2),
    satisfies_post(Act, Type, Params, binding, B3),
    satisfies_pre(Act, Type, Params, check, C1),
    satisfies_run(Act, Type, Params, check, C2),
    satisfies_post(Act, Type, Params, check, C3),
    append([B1, C1, B2, C2, B3, C3], Proof).

%!  interprets_to(+Action, -Task) is nondet.
%
%   Task is a parameterised task individual that Action plausibly
%   executes: an individual of the task type, executed in Action
%   (dul:isExecutedIn), with one dul:hasParameter per parameter, an
%   anonymous individual of the demonstrated filler's types playing the
%   parameter's role (dul:hasRole) and linked to the filler
%   (nrp:demonstratedBy). Asserted once, in graph `abstraction/<trace id>`;
%   asking again gives the same individual.
%
%   @error existence_error(task_parameters, TaskType) if an interpreted
%          task type has no nrp:taskParameters in the ontology.

interprets_to(Act, Task) :-
    % interpret first, then project: asserting while the triple store is
    % being enumerated would let the new task parameters join the search
    findall(i(Type, Params, Proof), interpretation(Act, Type, Params, Proof), Found),
    member(i(Type, Params, Proof), Found),
    once(project_task(Act, Type, Params, Proof, Task)).

project_task(Act, Type, Params, Proof, Task) :-
    task_iri(Act, Type, Params, Task),
    (   rdf(Task, rdf:type, _)
    ->  true
    ;   abstraction_graph(Act, Graph),
        task_roles(Type, Roles),
        parameter_goals(Task, Roles, Params, 1, ParamGoals),
        span_actions(Act, Acts),
        findall(holds(Task, dul:isExecutedIn, A), member(A, Acts), Executed),
        append([instance_of(Task, Type)|Executed], ParamGoals, Goals),
        with_graph(Graph, kb_project(Goals)),
        retractall(task_proof(Task, _)),
        assertz(task_proof(Task, Proof))
    ).

task_iri(span(First, Last, _), Type, Params, Task) :- !,
    task_iri(First, Type, Params, Task0),
    iri_local(Last, LastLocal),
    format(atom(Task), '~w_to_~w', [Task0, LastLocal]).
task_iri(Act, Type, Params, Task) :-
    sub_atom(Act, B, _, A, '#'), !,
    sub_atom(Act, 0, B, _, NS0), atom_concat(NS0, '#', NS),
    sub_atom(Act, _, A, 0, ActLocal),
    iri_local(Type, TypeLocal),
    term_hash(Params, H),
    format(atom(Task), '~wTask_~w_~w_~16r', [NS, ActLocal, TypeLocal, H]).

iri_local(IRI, Local) :-
    (   sub_atom(IRI, B, _, 0, Local0), sub_atom(IRI, B, 1, _, '#')
    ->  sub_atom(Local0, 1, _, 0, Local)
    ;   Local = IRI
    ).

abstraction_graph(span(First, _, _), Graph) :- !,
    abstraction_graph(First, Graph).
abstraction_graph(Act, Graph) :-
    (   rdf(Act, rdf:type, _, G0), atom_concat('neem/', Id, G0)
    ->  atom_concat('abstraction/', Id, Graph)
    ;   Graph = abstraction
    ).

task_roles(Type, Roles) :-
    (   rdf(Type, nrp:taskParameters, List), rdf_list(List, Roles0)
    ->  Roles = Roles0
    ;   existence_error(task_parameters, Type)
    ).

parameter_goals(_, [], [], _, []).
parameter_goals(Task, [Role|Roles], [Filler|Fillers], K, Goals) :-
    format(atom(Par), '~w_param~w', [Task, K]),
    format(atom(RoleInd), '~w_role~w', [Task, K]),
    findall(instance_of(Par, T), ( nonvar(Filler), rdf(Filler, rdf:type, T), T \== 'http://www.w3.org/2002/07/owl#NamedIndividual' ), Types),
    (   nonvar(Filler) -> Link = [holds(Par, nrp:demonstratedBy, Filler)] ; Link = [] ),
    K1 is K + 1,
    parameter_goals(Task, Roles, Fillers, K1, Rest),
    append([ [holds(Task, dul:hasParameter, Par), instance_of(RoleInd, Role), holds(Par, dul:hasRole, RoleInd)],
             Types, Link, Rest ], Goals).

span_actions(span(_, _, Acts), Acts) :- !.
span_actions(Act, [Act]).

%!  action_change(+Action, -Kind) is det.
%
%   Kind is `must` if a grasp begins or ends during Action, or a relation
%   of an object held at its beginning or end changes; `may` if other
%   relations change; `none` if nothing changes.

action_change(Act, Kind) :-
    scope_relations(Act, initial, Initial),
    scope_relations(Act, terminal, Terminal),
    ord_symdiff(Initial, Terminal, Changed),
    (   Changed == []
    ->  Kind = none
    ;   ord_union(Initial, Terminal, All),
        member(R, Changed), involves_hold(R, All)
    ->  Kind = must
    ;   Kind = may
    ).

scope_relations(Act, Scope, Set) :-
    findall(R, ( scope_situation(Scope, Act, S), relation_in(R, S) ), Rs),
    sort(Rs, Set).

relation_in(grasped(O, G), S) :- object_grasped(O, G, S).
relation_in(supported(O, X), S) :- object_supported(O, X, S).
relation_in(contained(O, C), S) :- object_contained(O, C, S).
relation_in(touching(A, B), S) :- objects_touch(A, B, S), A @< B.

involves_hold(grasped(_, _), _) :- !.
involves_hold(R, All) :-
    arg(_, R, O),
    memberchk(grasped(O, _), All), !.

%!  actions_interpret_to(+Actions, -Tasks) is nondet.
%
%   Tasks is a candidate task sequence for the action sequence Actions:
%   one task per action that must be interpreted, at most one for those
%   that may; enumerated lazily on backtracking, without duplicates.
%
%   An action that must be interpreted but fits no task alone may be
%   merged with up to MaxSpan - 1 neighbours (`merge_span/1`, 3) into a
%   run whose joint interval executes one task (its initial situations
%   the first action's, its terminal ones the last's; conditions.pl,
%   span/3): the seed's "sequence of actions executing some common task"
%   (4.1.9). Such a task's proof begins with `merged(Actions, Because)`.
%
%   Order: breadth first over the choices, not depth first. Every action
%   has its choices in order (its own interpretations, most specific
%   first; `nothing` for one that may be left out; then the merged runs
%   that start at it, shorter first), and a candidate's cost is the sum of
%   its choices' positions: the candidates of cost 0 (every first choice),
%   then of cost 1 (one action's second choice, early or late), and so on.
%   So an early choice that cannot be grounded is left as soon as a late
%   one, and fewer merges and more specific types come first. Fails if
%   there is no candidate (see abstraction/2 for why).

actions_interpret_to(Actions, Tasks) :-
    action_choice_lists(Actions, Choices),
    distinct(Tasks, choose_best_first(Choices, Tasks)).

%!  merge_span(-MaxActions) is det.
%
%   How many consecutive actions abstraction merges into one task at most.

merge_span(3).

action_choice_lists(Actions, Choices) :-
    maplist(single_choices, Actions, Singles),
    merged_choices(Actions, Singles, Merged),
    maplist(append, Singles, Merged, Choices).

single_choices(Act, Choices) :-
    action_change(Act, Kind),
    (   Kind == none
    ->  Choices = [nothing]
    ;   findall(task(T), interprets_to(Act, T), Ts),
        (   Kind == must -> Choices = Ts ; append(Ts, [nothing], Choices) )
    ).

%   merged_choices(+Actions, +Singles, -Merged): per action, the merged
%   runs that start at it and cover an action that must be interpreted and
%   has no interpretation of its own: span(Task, N) covers N actions.
merged_choices(Actions, Singles, Merged) :-
    length(Actions, N),
    findall(K, ( nth1(K, Singles, []) ), Lonely),
    merge_span(Max),
    findall(I-span(T, Len),
            ( member(K, Lonely),
              between(2, Max, Len),
              Lo is max(1, K - Len + 1), Hi is min(K, N - Len + 1),
              between(Lo, Hi, I),
              J is I + Len - 1,
              run(Actions, I, J, Run),
              Run = [First|_], last(Run, Last),
              nth1(K, Actions, Needed),
              merged_task(span(First, Last, Run), Needed, T) ),
            Found0),
    sort(Found0, Found),
    numlist_choices(1, N, Found, Merged).

numlist_choices(I, N, _, []) :- I > N, !.
numlist_choices(I, N, Found, [Cs|Css]) :-
    findall(C, member(I-C, Found), Cs0),
    predsort(shorter_first, Cs0, Cs),
    I1 is I + 1,
    numlist_choices(I1, N, Found, Css).

shorter_first(Order, span(T1, L1), span(T2, L2)) :-
    compare(Order, L1-T1, L2-T2).

run(Actions, I, J, Run) :-
    findall(A, ( between(I, J, K), nth1(K, Actions, A) ), Run).

merged_task(Span, Needed, Task) :-
    Span = span(_, _, Run0),
    kept_in_hand(Run0),
    interprets_to(Span, Task),
    Span = span(_, _, Run),
    (   task_proof(Task, [merged(_, _)|_])
    ->  true
    ;   retract(task_proof(Task, Proof)),
        iri_local_list(Run, Names),
        iri_local(Needed, NeededName),
        format(string(Because), "~w changes what the hand holds and fits no task alone; ~w together execute it",
               [NeededName, Names]),
        assertz(task_proof(Task, [merged(Run, Because)|Proof]))
    ).

%!  kept_in_hand(+Run) is semidet.
%
%   Run (consecutive actions) may execute one task only if whatever a hand
%   holds where the run begins or ends is in touch with something (the hand,
%   a support, anything) all the time from the run's begin to just after
%   its end: a
%   grasp lost for a moment while the fingers keep touching (a regrasp), or
%   a support that ends before the contact does, but not an object that
%   falls from the hand and lands somewhere (a slip, not a task).

kept_in_hand(Run) :-
    Run = [First|_], last(Run, Last),
    findall(O, ( (   has_initial_situation(First, S)
                 ;   has_terminal_situation(Last, S)
                 ),
                 relation_holds(grasped(O, _), S) ),
            Held0),
    sort(Held0, Held),
    has_time_interval(First, Begin, _),
    has_time_interval(Last, _, End),
    forall(member(O, Held), never_free(O, Run, Begin, End)).

%   never_free(+Object, +Run, +Begin, +End): the states of the run's
%   situations in which Object is grasped, touches or is supported cover
%   Begin..End (End a little after the run's) without a gap.
never_free(O, Run, Begin, End) :-
    findall(B-E,
            ( member(A, Run),
              ( has_initial_situation(A, S) ; has_runtime_situation(A, S) ; has_terminal_situation(A, S) ),
              in_touch(O, S),
              situation_state(S, St),
              has_time_interval(St, B, E0),
              ( number(E0) -> E = E0 ; E = inf ) ),
            Intervals0),
    msort(Intervals0, Intervals),
    Beyond is End + 0.001,           % and still in touch as the run ends: not let go into the air
    covers(Intervals, Begin, Beyond).

in_touch(O, S) :- relation_holds(grasped(O, _), S), !.
in_touch(O, S) :- relation_holds(touching(O, _), S), !.
in_touch(O, S) :- relation_holds(touching(_, O), S), !.
in_touch(O, S) :- relation_holds(supported(O, _), S).

covers(_, Cur, End) :- Cur >= End, !.
covers([B-E|Rest], Cur, End) :-
    B =< Cur + 1.0e-6, !,
    (   E == inf -> true ; Cur1 is max(Cur, E), covers(Rest, Cur1, End) ).
covers([_|Rest], Cur, End) :-     % an interval that begins later: keep looking for one reaching Cur
    covers(Rest, Cur, End).

iri_local_list(IRIs, Text) :-
    maplist(iri_local, IRIs, Locals),
    atomic_list_concat(Locals, ', ', Text).

%   choose_best_first(+Choices, -Tasks): the candidates in order of cost
%   (the sum of the chosen positions), then depth first.
choose_best_first(Choices, Tasks) :-
    capacities(Choices, Caps, Max),
    between(0, Max, Budget),
    choose_cost(Caps, Budget, Tasks).

%   capacities(+Choices, -ChoicesCaps, -Total): each action's choices with
%   the largest cost the actions after it can still add.
capacities([], [], 0).
capacities([Cs|Css], [Cs-Rest|Rest1], Total) :-
    capacities(Css, Rest1, Rest),
    length(Cs, L),
    Total is Rest + max(0, L - 1).

choose_cost([], 0, []).
choose_cost([Cs-Cap|Css], Budget, Tasks) :-
    nth0(I, Cs, C),
    (   I > Budget -> !, fail ; true ),
    B1 is Budget - I,
    B1 =< Cap,
    (   C = task(T)
    ->  Tasks = [T|Rest], Css1 = Css
    ;   C = span(T, Len)
    ->  Tasks = [T|Rest], Skip is Len - 1, length(Skipped, Skip), append(Skipped, Css1, Css)
    ;   Tasks = Rest, Css1 = Css
    ),
    choose_cost(Css1, B1, Rest).

%!  abstraction(+Episode, -Result) is nondet.
%
%   Result is `candidate(Tasks)` for each candidate task sequence of the
%   demonstration Episode (lazily, on backtracking, in the order of
%   actions_interpret_to/2), or, when there is none, once
%   `no_interpretation(Action, Why)`: Action is the first action that must
%   be interpreted and cannot be, alone or merged with its neighbours, and
%   Why lists, for each task type, the condition at which it failed (for
%   the action alone), `failure(TaskType, Phase, Scope, Condition)`, the
%   task types that got furthest first.

abstraction(Episode, Result) :-
    neem_actions(Episode, Actions),
    action_choice_lists(Actions, Choices),
    (   \+ choose_best_first(Choices, _)
    ->  (   nth1(I, Choices, []), nth1(I, Actions, Failed), \+ covered(I, Choices)
        ->  true
        ;   nth1(I, Choices, []), nth1(I, Actions, Failed)
        ->  true
        ;   Actions = [Failed|_]
        ),
        diagnose(Failed, Why),
        Result = no_interpretation(Failed, Why)
    ;   distinct(Tasks, choose_best_first(Choices, Tasks)),
        Result = candidate(Tasks)
    ).

%   covered(+K, +Choices): a merged run starting before action K covers it.
covered(K, Choices) :-
    nth1(I, Choices, Cs), I < K,
    member(span(_, Len), Cs),
    I + Len - 1 >= K, !.

diagnose(Act, Why) :-
    nb_setval(nrp_failure, []),
    task_types(Types),
    forall(member(T, Types),
           \+ diagnosing(Act, T, satisfies_all(Act, T, _, _))),
    nb_getval(nrp_failure, Failures),
    findall(P-failure(T, Ph, S, C), member(T-failure(P, Ph, S, C), Failures), Keyed),
    sort(1, @>=, Keyed, Sorted),
    pairs_values(Sorted, Why).

%!  task_info(+Task, -Info) is det.
%
%   Info describes a task individual made by interprets_to/2:
%   `task(Type, Action, Begin, End, Params, Proof, Actions)`, Params a list
%   of `param(Role, Filler)`; Actions are the actions that execute it in
%   time order (more than one for a merged run), Action the first, Begin
%   and End the run's.

task_info(Task, task(Type, Act, Begin, End, Params, Proof, Acts)) :-
    rdf(Task, rdf:type, Type), Type \== 'http://www.w3.org/2002/07/owl#NamedIndividual', !,
    findall(B-A, ( rdf(Task, dul:isExecutedIn, A), has_time_interval(A, B, _) ), Timed0),
    keysort(Timed0, Timed), pairs_values(Timed, Acts),
    Acts = [Act|_], last(Acts, LastAct),
    has_time_interval(Act, Begin, _),
    has_time_interval(LastAct, _, End),
    findall(K-param(Role, Filler),
            ( rdf(Task, dul:hasParameter, Par),
              sub_atom(Par, _, _, N, '_param'), sub_atom(Par, _, N, 0, KA), atom_number(KA, K),
              rdf(Par, dul:hasRole, R), rdf(R, rdf:type, Role),
              (   rdf(Par, nrp:demonstratedBy, Filler) -> true ; Filler = none ) ),
            KParams),
    keysort(KParams, Sorted), pairs_values(Sorted, Params),
    (   task_proof(Task, Proof) -> true ; Proof = [] ).
