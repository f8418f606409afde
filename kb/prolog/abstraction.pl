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
:- use_module(neem, [neem_actions/2, has_time_interval/3, object_grasped/3,
                     object_supported/3, objects_touch/3, object_contained/3]).
:- use_module(conditions, [scope_situation/3, diagnosing/3]).
:- use_module(tasks, [task_type/1, satisfies_pre/5, satisfies_run/5, satisfies_post/5]).
:- use_module(library(semweb/rdf11), [rdf/3, rdf/4, rdf_list/2]).
:- use_module(library(lists), [member/2, append/2, append/3, nth1/3]).
:- use_module(library(apply), [maplist/3]).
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
        with_graph(Graph,
                   kb_project([ instance_of(Task, Type),
                                holds(Task, dul:isExecutedIn, Act)
                              | ParamGoals ])),
        retractall(task_proof(Task, _)),
        assertz(task_proof(Task, Proof))
    ).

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
%   that may; enumerated lazily on backtracking, without duplicates, the
%   more specific interpretations first. Fails if an action that must be
%   interpreted has no interpretation (see abstraction/2 for why).

actions_interpret_to(Actions, Tasks) :-
    maplist(action_choices, Actions, Choices),
    \+ memberchk([], Choices),
    distinct(Tasks, choose(Choices, Tasks)).

action_choices(Act, Choices) :-
    action_change(Act, Kind),
    (   Kind == none
    ->  Choices = [nothing]
    ;   findall(task(T), interprets_to(Act, T), Ts),
        (   Kind == must -> Choices = Ts ; append(Ts, [nothing], Choices) )
    ).

choose([], []).
choose([Cs|Css], Tasks) :-
    member(C, Cs),
    (   C = task(T) -> Tasks = [T|Rest] ; Tasks = Rest ),
    choose(Css, Rest).

%!  abstraction(+Episode, -Result) is nondet.
%
%   Result is `candidate(Tasks)` for each candidate task sequence of the
%   demonstration Episode (lazily, on backtracking), or, when there is
%   none, once `no_interpretation(Action, Why)`: Action is the first
%   action that must be interpreted and cannot be, and Why lists, for
%   each task type, the condition at which it failed,
%   `failure(TaskType, Phase, Scope, Condition)`, the task types that got
%   furthest first.

abstraction(Episode, Result) :-
    neem_actions(Episode, Actions),
    maplist(action_choices, Actions, Choices),
    (   nth1(I, Choices, []), nth1(I, Actions, Failed)
    ->  diagnose(Failed, Why),
        Result = no_interpretation(Failed, Why)
    ;   distinct(Tasks, choose(Choices, Tasks)),
        Result = candidate(Tasks)
    ).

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
%   `task(Type, Action, Begin, End, Params, Proof)`, Params a list of
%   `param(Role, Filler)`.

task_info(Task, task(Type, Act, Begin, End, Params, Proof)) :-
    rdf(Task, rdf:type, Type), Type \== 'http://www.w3.org/2002/07/owl#NamedIndividual', !,
    rdf(Task, dul:isExecutedIn, Act),
    has_time_interval(Act, Begin, End),
    findall(K-param(Role, Filler),
            ( rdf(Task, dul:hasParameter, Par),
              sub_atom(Par, _, _, N, '_param'), sub_atom(Par, _, N, 0, KA), atom_number(KA, K),
              rdf(Par, dul:hasRole, R), rdf(R, rdf:type, Role),
              (   rdf(Par, nrp:demonstratedBy, Filler) -> true ; Filler = none ) ),
            KParams),
    keysort(KParams, Sorted), pairs_values(Sorted, Params),
    (   task_proof(Task, Proof) -> true ; Proof = [] ).
