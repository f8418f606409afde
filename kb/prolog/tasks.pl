:- module(tasks,
    [ satisfies_pre/2,        % +Action, ?TaskType
      satisfies_run/2,        % +Action, ?TaskType
      satisfies_post/2,       % +Action, ?TaskType
      satisfies_pre/5,        % +Action, ?TaskType, ?Params, +Phase, -Proof
      satisfies_run/5,
      satisfies_post/5,
      task_type/1             % ?TaskType
    ]).
/** <module> What tasks mean: pre-, runtime and postconditions

One clause group per task type (seed, section 4.1.2.3): the conditions that
hold at the beginning (`initial` situations), during (`runtime`) and at the
end (`terminal`) of an action that executes the task. The condition
language is documented in conditions.pl; the parameters list `[O, G, ...]`
is positional and follows the task type's `nrp:taskParameters` roles in
nrp.ttl (e.g. grasped object, gripper, supporter).

Written against the recorder's semantics: support means "rests on or hangs
from, and is not held", so a held object is never supported; while held it
touches what it will be taken off or put onto.
*/

:- use_module(query, [kb_iri/2, op(1150, xfx, ?>)]).
:- use_module(conditions, [conditions/5]).
:- use_module(library(solution_sequences), [distinct/2]).

:- discontiguous satisfies_pre/5, satisfies_run/5, satisfies_post/5.

%!  satisfies_pre(+Action, ?TaskType) is nondet.
%!  satisfies_run(+Action, ?TaskType) is nondet.
%!  satisfies_post(+Action, ?TaskType) is nondet.
%
%   Action satisfies the pre-, runtime or postconditions of TaskType, each
%   on its own (parameters not shared across the three).

satisfies_pre(Act, Type) :- satisfied(satisfies_pre, Act, Type).
satisfies_run(Act, Type) :- satisfied(satisfies_run, Act, Type).
satisfies_post(Act, Type) :- satisfied(satisfies_post, Act, Type).

satisfied(Pred, Act, Type0) :-
    (   nonvar(Type0) -> kb_iri(Type0, Type) ; Type = Type0 ),
    task_type(Type),
    once(( call(Pred, Act, Type, Params, binding, _),
           call(Pred, Act, Type, Params, check, _) )),
    (   var(Type0) -> Type0 = Type ; true ).

%!  task_type(?TaskType) is nondet.
%
%   TaskType has a definition here.

task_type(Type) :-
    distinct(Type, clause(satisfies_pre(_, Type, _, _, _), _)).

%!  satisfies_pre(+Action, ?TaskType, ?Params, +Phase, -Proof) is nondet.
%!  satisfies_run(+Action, ?TaskType, ?Params, +Phase, -Proof) is nondet.
%!  satisfies_post(+Action, ?TaskType, ?Params, +Phase, -Proof) is nondet.
%
%   The conditions of TaskType's Phase (`binding` or `check`) hold for
%   Action with the parameters Params; Proof lists why.

% ------------------------------------------------------------ free hand
satisfies_pre(A, soma:'Reaching', [G, _], P, Pr) ?>
    conditions(A, initial, P, [gripper(G), none(grasped(_, G))], Pr).
satisfies_run(A, soma:'Reaching', [_, _], P, Pr) ?>
    conditions(A, runtime, P, [], Pr).
satisfies_post(A, soma:'Reaching', [G, O], P, Pr) ?>
    conditions(A, terminal, P, [touching(G, O), none(grasped(_, G))], Pr).

satisfies_pre(A, soma:'Retracting', [G, O], P, Pr) ?>
    conditions(A, initial, P, [gripper(G), touching(G, O), none(grasped(_, G))], Pr).
satisfies_run(A, soma:'Retracting', [_, _], P, Pr) ?>
    conditions(A, runtime, P, [], Pr).
satisfies_post(A, soma:'Retracting', [G, O], P, Pr) ?>
    conditions(A, terminal, P, [none(touching(G, O)), none(grasped(_, G))], Pr).

satisfies_pre(A, soma:'Pushing', [G, O, S], P, Pr) ?>
    conditions(A, initial, P, [gripper(G), touching(G, O), supported(O, S), none(grasped(O, G))], Pr).
satisfies_run(A, soma:'Pushing', [G, O, S], P, Pr) ?>
    conditions(A, runtime, P, [touching(G, O), supported(O, S)], Pr).
satisfies_post(A, soma:'Pushing', [G, O, S], P, Pr) ?>
    conditions(A, terminal, P, [supported(O, S), none(grasped(O, G)), moved(O, 0.02)], Pr).

% ------------------------------------------------------------ grasp and release
satisfies_pre(A, soma:'Grasping', [O, G], P, Pr) ?>
    conditions(A, initial, P, [none(grasped(O, G))], Pr).
satisfies_run(A, soma:'Grasping', [_, _], P, Pr) ?>
    conditions(A, runtime, P, [], Pr).
satisfies_post(A, soma:'Grasping', [O, G], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G)], Pr).

satisfies_pre(A, soma:'Releasing', [O, G, _], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G)], Pr).
satisfies_run(A, soma:'Releasing', [_, _, _], P, Pr) ?>
    conditions(A, runtime, P, [], Pr).
satisfies_post(A, soma:'Releasing', [O, G, S], P, Pr) ?>
    conditions(A, terminal, P, [soon(touching_other(O, G, S), 0.2), none(grasped(O, G))], Pr).

satisfies_pre(A, soma:'Holding', [O, G], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), none(touching_other(O, G, _))], Pr).
satisfies_run(A, soma:'Holding', [O, G], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, soma:'Holding', [O, G], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), none(touching_other(O, G, _)), still(O, 0.01)], Pr).

% ------------------------------------------------------------ off and onto things
satisfies_pre(A, soma:'PickingUp', [O, G, S], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), touching_other(O, G, S)], Pr).
satisfies_run(A, soma:'PickingUp', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, soma:'PickingUp', [O, G, S], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), none(touching(O, S)), none(supported(O, _))], Pr).

satisfies_pre(A, soma:'Lifting', [O, G, S], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), touching_other(O, G, S)], Pr).
satisfies_run(A, soma:'Lifting', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, soma:'Lifting', [O, G, S], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), none(touching(O, S)), moved_up(O, 0.01)], Pr).

satisfies_pre(A, soma:'PuttingDown', [O, G, _], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), none(supported(O, _))], Pr).
satisfies_run(A, soma:'PuttingDown', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, soma:'PuttingDown', [O, G, S], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), touching_other(O, G, S), moved(O, 0.01)], Pr).

satisfies_pre(A, soma:'Placing', [O, G, _], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), none(supported(O, _))], Pr).
satisfies_run(A, soma:'Placing', [_, _, _], P, Pr) ?>
    conditions(A, runtime, P, [], Pr).
satisfies_post(A, soma:'Placing', [O, G, S], P, Pr) ?>
    conditions(A, terminal, P, [soon(touching_other(O, G, S), 0.2), none(grasped(O, G))], Pr).

satisfies_pre(A, nrp:'Stacking', [O, G, _], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), none(supported(O, _))], Pr).
satisfies_run(A, nrp:'Stacking', [_, _, _], P, Pr) ?>
    conditions(A, runtime, P, [], Pr).
satisfies_post(A, nrp:'Stacking', [O, G, S], P, Pr) ?>
    conditions(A, terminal, P, [soon(touching_other(O, G, S), 0.2), supported(S, _), is_a(S, dul:'DesignedArtifact'),
                                not_a(S, soma:'DesignedFurniture'), none(grasped(O, G))], Pr).

satisfies_pre(A, soma:'Transporting', [O, G], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), none(supported(O, _))], Pr).
satisfies_run(A, soma:'Transporting', [O, G], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, soma:'Transporting', [O, G], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), none(supported(O, _)), moved(O, 0.05)], Pr).

satisfies_pre(A, nrp:'MakingContact', [O, G, _], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), none(touching_other(O, G, _))], Pr).
satisfies_run(A, nrp:'MakingContact', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, nrp:'MakingContact', [O, G, S], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), touching_other(O, G, S)], Pr).

satisfies_pre(A, nrp:'Sliding', [O, G, S], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), touching_other(O, G, S)], Pr).
satisfies_run(A, nrp:'Sliding', [O, G, S], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G), touching_other(O, G, S)], Pr).
satisfies_post(A, nrp:'Sliding', [O, G, S], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), touching_other(O, G, S), moved(O, 0.02)], Pr).

% ------------------------------------------------------------ pegs and holes
satisfies_pre(A, nrp:'InsertHoleOntoPeg', [O, G, _], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), has_feature(O, nrp:'Hole'), none(supported(O, _))], Pr).
satisfies_run(A, nrp:'InsertHoleOntoPeg', [_, _, _], P, Pr) ?>
    conditions(A, runtime, P, [], Pr).
satisfies_post(A, nrp:'InsertHoleOntoPeg', [O, _, Peg], P, Pr) ?>
    conditions(A, terminal, P, [supported(O, Peg), is_a(Peg, nrp:'Peg')], Pr).

satisfies_pre(A, nrp:'ExtractHoleFromPeg', [O, G, Peg], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), has_feature(O, nrp:'Hole'), touching(O, Peg),
                               is_a(Peg, nrp:'Peg')], Pr).
satisfies_run(A, nrp:'ExtractHoleFromPeg', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, nrp:'ExtractHoleFromPeg', [O, G, Peg], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), none(touching(O, Peg)), none(supported(O, _))], Pr).

satisfies_pre(A, nrp:'PegInHoleInsertion', [O, G, _], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), is_a(O, nrp:'Peg'), none(contained(O, _))], Pr).
satisfies_run(A, nrp:'PegInHoleInsertion', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, nrp:'PegInHoleInsertion', [O, _, H], P, Pr) ?>
    conditions(A, terminal, P, [contained(O, H), has_feature(H, nrp:'Hole')], Pr).

satisfies_pre(A, nrp:'ExtractPegFromHole', [O, G, H], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), is_a(O, nrp:'Peg'), contained(O, H), has_feature(H, nrp:'Hole')], Pr).
satisfies_run(A, nrp:'ExtractPegFromHole', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, nrp:'ExtractPegFromHole', [O, G, H], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), none(contained(O, H))], Pr).

% ------------------------------------------------------------ containers
satisfies_pre(A, nrp:'PuttingInto', [O, G, _], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), none(contained(O, _)), not_a(O, nrp:'Peg')], Pr).
satisfies_run(A, nrp:'PuttingInto', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, nrp:'PuttingInto', [O, _, C], P, Pr) ?>
    conditions(A, terminal, P, [contained(O, C), is_a(C, soma:'DesignedContainer')], Pr).

satisfies_pre(A, nrp:'TakingOutOf', [O, G, C], P, Pr) ?>
    conditions(A, initial, P, [grasped(O, G), contained(O, C), is_a(C, soma:'DesignedContainer')], Pr).
satisfies_run(A, nrp:'TakingOutOf', [O, G, _], P, Pr) ?>
    conditions(A, runtime, P, [grasped(O, G)], Pr).
satisfies_post(A, nrp:'TakingOutOf', [O, G, C], P, Pr) ?>
    conditions(A, terminal, P, [grasped(O, G), none(contained(O, C))], Pr).
