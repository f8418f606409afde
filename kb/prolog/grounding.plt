%   Grounding designators in the lab workcell (sim/scenes/lab.ttl: a table,
%   a pedestal, a shopping basket, one healing salve with a hole and a grasp
%   point, a shelf with one mounting bar with a tip, a UR5e with a 2F-85
%   gripper and its two fingers) and the skill knowledge of skills.ttl.

:- begin_tests(grounding, [ setup(( nrp_load_ontologies, load_scene_map(lab, _) )),
                            cleanup(kb_unload('scene/lab')) ]).
:- use_module(nrp, [nrp_load_ontologies/0]).
:- use_module(grounding, [relaxation_levels/2, designate/5, assign_objects/3, skill_parameter/4]).
:- use_module(query, [kb_iri/2]).
:- use_module(graphs, [kb_unload/1]).
:- use_module(tests/fixtures, [load_scene_map/2]).
:- use_module(library(lists), [member/2]).
:- use_module(library(apply), [maplist/3]).
:- use_module(library(yall), [(>>)/4]).

lab(Local, IRI) :- atom_concat('http://w3id.org/nrp/scene/lab#', Local, IRI).

iris(CURIEs, IRIs) :- maplist(kb_iri, CURIEs, IRIs).

%   designations(+DemoType, +Requirements, -Designations): every answer of
%   designate/5 in the lab, in order, as Local-Via-Steps.
designations(Type, Reqs, Designations) :-
    kb_iri(Type, T),
    findall(Local-Via-Steps,
            ( designate('scene/lab', Type, Reqs, O, relaxation(T0, Via, Steps)),
              T0 == T,
              lab(Local, O) ),
            Designations).

% ------------------------------------------------------------ relaxation_levels/2

test(relaxation_levels) :-
    relaxation_levels(shop:'BatteryPack', Levels),
    iris([shop:'BatteryPack', shop:'HangingProduct', shop:'Product', dul:'DesignedArtifact',
          dul:'PhysicalArtifact', dul:'PhysicalObject', dul:'Object', dul:'Entity'], Classes),
    maplist([C, [C]]>>true, Classes, Expected),
    Levels == Expected.

test(relaxation_levels_of_a_hand) :-
    relaxation_levels(soma:'Hand', [[Hand], [Prehensile], [Effector]|_]),
    iris([soma:'Hand', soma:'PrehensileEffector', soma:'PhysicalEffector'], [Hand, Prehensile, Effector]).

% ------------------------------------------------------------ designate/5

%   The lab has no battery pack: the demonstrated type is relaxed to its
%   parent, and the lab's salve (which has a hole) stands for it.
test(battery_pack_relaxed_to_the_salve) :-
    designations(shop:'BatteryPack', [feature(nrp:'Hole')], Ds),
    kb_iri(shop:'HangingProduct', Hanging),
    Ds == ['HealingSalve_0'-Hanging-1].

%   A demonstrator's hand is the robot's gripper: a prehensile effector, one
%   level up.
test(hand_relaxed_to_the_gripper) :-
    designations(soma:'Hand', [type(soma:'PrehensileEffector')], Ds),
    kb_iri(soma:'PrehensileEffector', Prehensile),
    Ds == ['Robotiq2F85_0'-Prehensile-1].

%   Without requirements, further relaxation finds the fingers and the arm
%   (physical effectors, two levels up), after the gripper, by IRI; never
%   anything as generic as a physical object (the floor, the table).
test(most_specific_first_then_by_iri) :-
    designations(soma:'Hand', [], Ds),
    iris([soma:'PrehensileEffector', soma:'PhysicalEffector'], [Prehensile, Effector]),
    Ds == ['Robotiq2F85_0'-Prehensile-1, 'Robotiq2F85_0_LeftFinger'-Effector-2,
           'Robotiq2F85_0_RightFinger'-Effector-2, 'UR5e_0'-Effector-2].

test(exact_type_needs_no_relaxation) :-
    designations(shop:'ShelfMountingBar', [type(nrp:'Peg'), feature(nrp:'Tip')], Ds),
    kb_iri(shop:'ShelfMountingBar', Bar),
    Ds == ['ShelfMountingBar_0'-Bar-0].

%   Relaxing keeps what the task needs (a hole: never the bar or the table)
%   and never crosses from one kind of thing to another (the subclasses of
%   dul:DesignedArtifact): a hanging dummy that needs a tip is not relaxed
%   onto the bar, a table that must contain is not relaxed onto the basket.
test(required_tip_not_found_across_kinds) :-
    designations(shop:'HangingDummy', [feature(nrp:'Tip')], Ds),
    Ds == [].

test(required_container_not_found_across_kinds) :-
    designations(shop:'Table', [type(soma:'DesignedContainer')], Ds),
    Ds == [].

test(required_hole_kept) :-
    designations(shop:'CerealBox', [feature(nrp:'Hole')], Ds),
    kb_iri(shop:'Product', Product),
    Ds == ['HealingSalve_0'-Product-2].

%   Without requirements a cereal box becomes the lab's one product, never
%   the pedestal, the bar, the shelf, the basket or the table.
test(relaxation_without_requirements) :-
    designations(shop:'CerealBox', [], Ds),
    kb_iri(shop:'Product', Product),
    Ds == ['HealingSalve_0'-Product-2].

test(any_type_and_not_type) :-
    designations(shop:'Table',
                 [any_type([nrp:'PlacementSurface', soma:'DesignedContainer', soma:'DesignedFurniture', nrp:'Peg'])],
                 Carriers),
    maplist([L-_-_, L]>>true, Carriers, Locals),
    Locals == ['Table_0', 'Pedestal_0', 'Shelf_0'],          % furniture, as the table is
    designations(shop:'Table', [not_type(soma:'DesignedFurniture')], NotFurniture),
    NotFurniture == [].

%   Features (holes, tips, grasp points) are parts of objects, never objects
%   themselves.
test(features_are_not_designated) :-
    \+ ( designate('scene/lab', shop:'HealingSalve', [], O, _), lab('HealingSalve_0_hole', O) ),
    \+ designate('scene/lab', nrp:'Hole', [type(nrp:'Hole')], _, _).

test(unknown_scene_designates_nothing, [fail]) :-
    designate('scene/nowhere', shop:'HealingSalve', [], _, _).

% ------------------------------------------------------------ assign_objects/3

%   Product, gripper and bar of a hanging demonstration with a battery pack,
%   in the lab.
test(assign_objects_hanging) :-
    findall(A, assign_objects('scene/lab',
                              [ d(product, shop:'BatteryPack', [feature(nrp:'Hole')]),
                                d(gripper, soma:'Hand', [type(soma:'PrehensileEffector')]),
                                d(bar, shop:'ShelfMountingBar', [type(nrp:'Peg'), feature(nrp:'Tip')]) ],
                              A),
            [Assignment]),
    maplist(lab, ['HealingSalve_0', 'Robotiq2F85_0', 'ShelfMountingBar_0'], [Salve, Gripper, Bar]),
    iris([shop:'BatteryPack', shop:'HangingProduct', soma:'Hand', soma:'PrehensileEffector',
          shop:'ShelfMountingBar'], [Pack, Hanging, Hand, Prehensile, BarType]),
    Assignment == [ product-a(Salve, relaxation(Pack, Hanging, 1)),
                    gripper-a(Gripper, relaxation(Hand, Prehensile, 1)),
                    bar-a(Bar, relaxation(BarType, BarType, 0)) ].

%   Lazily, the first designator varying slowest; two designators may name
%   the same object.
test(assign_objects_order) :-
    findall(P-G, ( assign_objects('scene/lab',
                                  [ d(p, shop:'BatteryPack', []), d(g, soma:'Hand', []) ],
                                  [p-a(PO, _), g-a(GO, _)]),
                   lab(P, PO), lab(G, GO) ),
            Pairs),
    length(Pairs, 4),                           % the one product x 4 effectors
    Pairs = [ 'HealingSalve_0'-'Robotiq2F85_0', 'HealingSalve_0'-'Robotiq2F85_0_LeftFinger',
              'HealingSalve_0'-'Robotiq2F85_0_RightFinger', 'HealingSalve_0'-'UR5e_0' ],
    once(assign_objects('scene/lab', [d(from, shop:'Table', []), d(onto, shop:'Table', [])],
                        [from-a(T, _), onto-a(T2, _)])),
    T == T2.

% ------------------------------------------------------------ skill_parameter/4

%   A setting for the task type wins over one for every task: a light touch
%   on a bar's tip, 5 N otherwise.
test(skill_parameter_for_the_task_type) :-
    once(skill_parameter(nrp:'InsertHoleOntoPeg', nrp:'MoveLinearRelativeContact', force_threshold, V1)),
    V1 =:= 3.0,
    once(skill_parameter(soma:'Grasping', nrp:'MoveLinearRelativeContact', force_threshold, V2)),
    V2 =:= 5.0,
    once(skill_parameter(soma:'Placing', nrp:'MoveLinearRelativeContact', force_threshold, V3)),
    V3 =:= 4.0.

%   nrp:TakingOutOf is a soma:PickingUp, and skills.ttl sets the MoveLinear
%   clearance for both (0.06 m above the container's rim, 0.04 m off a
%   surface). skill_parameter/4 takes the first setting for the type or any
%   superclass, in triple order, so the picking-up setting wins (and
%   InsertHoleOntoPeg's force threshold above wins over Placing's only by
%   coming first in the file). Expected: the most specific setting.
test(skill_parameter_most_specific_setting,
     [fixme('skill_parameter/4 does not prefer the task type\'s own setting over a superclass\'s')]) :-
    once(skill_parameter(nrp:'TakingOutOf', nrp:'MoveLinear', clearance, V)),
    V =:= 0.06.

%   ... or for a superclass of it: stacking is placing.
test(skill_parameter_for_a_superclass) :-
    once(skill_parameter(nrp:'Stacking', nrp:'MoveLinearRelativeContact', force_threshold, V)),
    V =:= 4.0.

test(skill_parameter_values) :-
    findall(T-S-N-V,
            ( member(T-S-N, [ (nrp:'InsertHoleOntoPeg')-(nrp:'SpiralSearchRelative')-extents_x,
                              (soma:'Grasping')-(nrp:'SpiralSearchRelative')-extents_x,
                              (soma:'PickingUp')-(nrp:'MoveLinear')-clearance,
                              (soma:'Grasping')-(nrp:'Grasp')-force,
                              (soma:'Retracting')-(nrp:'MoveLinear')-clearance ]),
              skill_parameter(T, S, N, V) ),
            Found),
    maplist([_-_-_-Value, Value]>>true, Found, Values),
    Values == [0.024, 0.006, 0.04, 40.0, 0.08].

%   Clearances are set for some task types only; an unknown parameter has
%   no value.
test(skill_parameter_missing) :-
    \+ skill_parameter(soma:'Grasping', nrp:'MoveLinear', clearance, _),
    \+ skill_parameter(soma:'Grasping', nrp:'Grasp', no_such_parameter, _).

test(skill_parameter_unknown_prefix, [error(existence_error(rdf_prefix, nope))]) :-
    skill_parameter(nope:'Grasping', nrp:'Grasp', force, _).

:- end_tests(grounding).
