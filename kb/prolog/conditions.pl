:- module(conditions,
    [ conditions/5,            % +Action, +Scope, +Phase, +Conditions, -Proofs
      scope_situation/3,       % +Scope, +Action, -Situation
      act_interval/3,          % +Action, -Begin, -End
      relation_holds/2,        % ?Relation, +Situation
      situation_trace_states/2,% +Situation, -TraceIds
      diagnosing/3             % +Action, +TaskType, :Goal
    ]).
/** <module> Conditions of tasks over the situations of an action

Task definitions (tasks.pl) state their pre-, runtime and postconditions as
lists of conditions, evaluated here over the initial, runtime or terminal
situations of an action (the *scope*: `initial`, `runtime`, `terminal`):

  | condition                  | holds when                                              |
  |----------------------------|---------------------------------------------------------|
  | grasped(O, G)              | in some situation of the scope O is held by G            |
  | supported(O, S)            | ... O rests on or hangs from S                           |
  | touching(A, B)             | ... A and B are in contact                               |
  | touching_other(O, X, S)    | ... O touches some S other than X                        |
  | contained(O, C)            | ... O is inside C                                        |
  | none(Relation)             | in **no** situation of the scope (forall, seed 4.1.2.3)  |
  | soon(Relation, Dt)         | at the end, or in a state that begins at most Dt seconds |
  |                            | after the action ends (an object let go just above a     |
  |                            | surface lands on it a moment later)                      |
  | is_a(X, Class)             | X is an instance of Class                                |
  | not_a(X, Class)            | X is not an instance of Class                            |
  | has_feature(X, Class)      | X has a feature (nrp:hasFeature) of Class                |
  | gripper(G)                 | G is a prehensile effector (hand, gripper) of the agent  |
  | moved(O, D)                | O's TF position moved more than D metres over the action |
  | moved_up(O, D)             | ... rose more than D metres                              |
  | still(O, D)                | ... moved less than D metres                             |

A task's conditions share variables (its parameters). They are evaluated in
two phases: `binding` conditions (relations, is_a, has_feature, gripper)
first, in all three scopes, then `check` conditions (none, not_a, moved...),
so that a negated condition quantifies over the situations with its
parameters already bound, whichever scope bound them.

The action may also be a run of consecutive actions, `span(First, Last,
Actions)` (abstraction.pl merges them when one of them fits no task alone):
its initial situations are First's, its terminal ones Last's, its runtime
ones those that are runtime for every action of the run, and its interval
goes from First's begin to Last's end.

Each proof step says what held and where: `held(Scope, Relation, Situation,
TraceStateIds)` (Scope `after` for soon/2), `absent(Scope, Relation)`, `fact(Condition)` or
`measured(Condition, Value)`.
*/

:- use_module(query, [holds/3, instance_of/2]).
:- use_module(neem, [has_time_interval/3, has_initial_situation/2, has_runtime_situation/2,
                     has_terminal_situation/2, situation_state/2, object_grasped/3,
                     object_supported/3, objects_touch/3, object_contained/3]).
:- use_module(tf, [tf_pose/3]).
:- use_module(library(apply), [include/3, exclude/3]).
:- use_module(library(lists), [member/2]).

:- meta_predicate diagnosing(+, +, 0).

%!  conditions(+Action, +Scope, +Phase, +Conditions, -Proofs) is nondet.
%
%   The conditions of Conditions that belong to Phase (`binding` or
%   `check`) hold for Action in Scope; Proofs lists one proof step each.

conditions(Act, Scope, Phase, Conds, Proofs) :-
    include(phase(Phase), Conds, Mine),
    conditions_(Mine, Act, Scope, Phase, 0, Proofs).

conditions_([], _, _, _, _, []).
conditions_([C|Cs], Act, Scope, Phase, N, [P|Ps]) :-
    (   condition(C, Act, Scope, P)
    *-> true
    ;   note_failure(N, Phase, Scope, C), fail
    ),
    N1 is N + 1,
    conditions_(Cs, Act, Scope, Phase, N1, Ps).

phase(binding, C) :- \+ check_condition(C).
phase(check, C) :- check_condition(C).

check_condition(none(_)).
check_condition(not_a(_, _)).
check_condition(moved(_, _)).
check_condition(moved_up(_, _)).
check_condition(still(_, _)).

condition(none(R), Act, Scope, absent(Scope, R)) :- !,
    forall(scope_situation(Scope, Act, S), \+ relation_holds(R, S)).
condition(is_a(X, C), _, _, fact(is_a(X, C))) :- !,
    instance_of(X, C).
condition(not_a(X, C), _, _, fact(not_a(X, C))) :- !,
    \+ instance_of(X, C).
condition(has_feature(X, C), _, _, fact(has_feature(X, F))) :- !,
    holds(X, nrp:hasFeature, F),
    instance_of(F, C).
condition(gripper(G), Act, _, fact(gripper(G))) :- !,
    first_action(Act, A0),
    holds(A0, dul:hasParticipant, Agent),
    holds(Agent, dul:hasPart, G),
    instance_of(G, soma:'PrehensileEffector').
condition(soon(R, _), Act, _, held(terminal, R, S, States)) :-
    scope_situation(terminal, Act, S),
    relation_holds(R, S),
    situation_trace_states(S, States).
condition(soon(R, Dt), Act, _, held(after, R, S, States)) :- !,
    act_interval(Act, _, End),
    relation_holds(R, S),
    situation_state(S, State),
    effective_state(State),
    has_time_interval(State, Begin, _),
    Begin > End, Begin =< End + Dt,
    situation_trace_states(S, States).
condition(moved(O, D), Act, _, measured(moved(O, D), M)) :- !,
    displacement(O, Act, V), V = [DX, DY, DZ],
    M is sqrt(DX*DX + DY*DY + DZ*DZ), M > D.
condition(moved_up(O, D), Act, _, measured(moved_up(O, D), DZ)) :- !,
    displacement(O, Act, [_, _, DZ]), DZ > D.
condition(still(O, D), Act, _, measured(still(O, D), M)) :- !,
    displacement(O, Act, [DX, DY, DZ]),
    M is sqrt(DX*DX + DY*DY + DZ*DZ), M < D.
condition(R, Act, Scope, held(Scope, R, S, States)) :-
    scope_situation(Scope, Act, S),
    relation_holds(R, S),
    situation_trace_states(S, States).

%!  scope_situation(+Scope, +Action, -Situation) is nondet.
%
%   Situation is an initial, runtime or terminal situation of Action, as
%   Scope is `initial`, `runtime` or `terminal` (see neem.pl
%   has_initial_situation/2 and its siblings).

scope_situation(initial, span(First, _, _), S) :- !, has_initial_situation(First, S).
scope_situation(terminal, span(_, Last, _), S) :- !, has_terminal_situation(Last, S).
scope_situation(runtime, span(First, _, Acts), S) :- !,
    has_runtime_situation(First, S),
    forall(member(A, Acts), has_runtime_situation(A, S)).
scope_situation(initial, Act, S) :- has_initial_situation(Act, S).
scope_situation(runtime, Act, S) :- has_runtime_situation(Act, S).
scope_situation(terminal, Act, S) :- has_terminal_situation(Act, S).

%!  act_interval(+Action, -Begin, -End) is semidet.
%
%   The time interval of an action or of a run of actions (span/3).

act_interval(span(First, Last, _), Begin, End) :- !,
    has_time_interval(First, Begin, _),
    has_time_interval(Last, _, End).
act_interval(Act, Begin, End) :-
    has_time_interval(Act, Begin, End).

first_action(span(First, _, _), First) :- !.
first_action(Act, Act).

%!  relation_holds(?Relation, +Situation) is nondet.
%
%   Relation (grasped/2, supported/2, touching/2, touching_other/3,
%   contained/2) holds in Situation.

relation_holds(grasped(O, G), S) :- object_grasped(O, G, S).
relation_holds(supported(O, X), S) :- object_supported(O, X, S).
relation_holds(touching(A, B), S) :- objects_touch(A, B, S).
relation_holds(touching_other(O, Except, X), S) :- objects_touch(O, X, S), X \== Except.
relation_holds(contained(O, C), S) :- object_contained(O, C, S).

%!  situation_trace_states(+Situation, -TraceIds) is det.
%
%   TraceIds are the ids (strings) in the demonstration trace of the states
%   that Situation manifests in: the state's own, or, for an effective
%   state that bridges trace states (neem.py, timing tolerances), theirs.

situation_trace_states(S, Ids) :-
    findall(Id, ( situation_state(S, St), state_trace_id(St, Id) ), Ids).

state_trace_id(St, Id) :-
    (   holds(St, nrp:hasTraceId, Id)
    *-> true
    ;   holds(St, nrp:bridges, Src), holds(Src, nrp:hasTraceId, Id)
    ).

%   A state that takes part in the actions' transitions: not one that was
%   bridged into an effective state or dropped as noise.
effective_state(St) :-
    \+ holds(St, nrp:bridgedInto, _),
    \+ holds(St, nrp:isNoise, _).

%   displacement(+Object, +Action, -[DX, DY, DZ]): TF position change of
%   Object from the action's begin to its end.
displacement(O, Act, [DX, DY, DZ]) :-
    act_interval(Act, T0, T1),
    tf_pose(O, T0, [X0, Y0, Z0|_]),
    tf_pose(O, T1, [X1, Y1, Z1|_]),
    DX is X1 - X0, DY is Y1 - Y0, DZ is Z1 - Z0.

		 /*******************************
		 *          DIAGNOSIS           *
		 *******************************/

%!  diagnosing(+Action, +TaskType, :Goal) is semidet.
%
%   Run Goal (an attempt to interpret Action as TaskType) while recording
%   the condition at which it got furthest before failing: the global
%   variable `nrp_failure` holds a list of `TaskType-failure(Progress,
%   Phase, Scope, Condition)`, one per task type (reset it to `[]` first).

diagnosing(Act, Type, Goal) :-
    setup_call_cleanup(b_setval(nrp_diagnose, Act-Type), Goal, b_setval(nrp_diagnose, [])).

note_failure(N, Phase, Scope, Cond) :-
    (   nb_current(nrp_diagnose, Act-Type), Act \== []
    ->  copy_term(Cond, Shown),            % unbound roles stay variables (JSON null)
        phase_rank(Phase, R), scope_rank(Scope, SR),
        Progress is SR * 1000 + R * 100 + N,   % pre < run < post, then binding < check
        (   nb_current(nrp_failure, Failures) -> true ; Failures = [] ),
        (   memberchk(Type-failure(Best, _, _, _), Failures), Best >= Progress
        ->  true
        ;   exclude(failure_of(Type), Failures, Others),
            nb_setval(nrp_failure, [Type-failure(Progress, Phase, Scope, Shown)|Others])
        )
    ;   true
    ).

failure_of(Type, T-_) :-
    T == Type.

phase_rank(binding, 0).
phase_rank(check, 1).

scope_rank(initial, 0).
scope_rank(runtime, 1).
scope_rank(terminal, 2).
