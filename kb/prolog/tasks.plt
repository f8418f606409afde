:- begin_tests(tasks, [setup(nrp_load_ontologies), cleanup(kb_unload(test_tasks))]).
:- use_module(nrp, [nrp_load_ontologies/0]).
:- use_module(query, [kb_project/1, with_graph/2]).
:- use_module(graphs, [kb_unload/1]).
:- use_module(neem, [object_grasped/3, objects_touch/3]).
:- use_module(tasks, [satisfies_pre/2, satisfies_post/2, task_type/1]).
:- use_module(abstraction, [interpretation/4]).
:- use_module(library(semweb/rdf11), [rdf_global_id/2]).

% A hand-built episode in Prolog, with projection: one action whose initial
% situation has the product on the table and whose terminal one has it held.
build :-
    kb_unload(test_tasks),
    with_graph(test_tasks, kb_project([
        instance_of(nrp:t_hand, soma:'Hand'),
        instance_of(nrp:t_agent, dul:'Person'),
        holds(nrp:t_agent, dul:hasPart, nrp:t_hand),
        instance_of(nrp:t_prod, shop:'HealingSalve'),
        instance_of(nrp:t_table, shop:'Table'),
        instance_of(nrp:t_act, dul:'Action'),
        holds(nrp:t_act, dul:hasParticipant, nrp:t_agent),
        has_time_interval(nrp:t_act, 1.0, 2.0),
        instance_of(nrp:t_s1, dul:'Situation'),
        instance_of(nrp:t_s2, dul:'Situation'),
        objects_touch(nrp:t_prod, nrp:t_table, nrp:t_s1),
        object_grasped(nrp:t_prod, nrp:t_hand, nrp:t_s2),
        instance_of(nrp:t_tr, soma:'SituationTransition'),
        holds(nrp:t_tr, nrp:manifestsIn, nrp:t_act),
        holds(nrp:t_tr, soma:hasInitialSituation, nrp:t_s1),
        holds(nrp:t_tr, soma:hasTerminalSituation, nrp:t_s2),
        holds(nrp:t_tr, soma:hasTerminalSituation, nrp:t_s1)
    ])).

test(projected_relations_are_retrievable, [setup(build), nondet]) :-
    object_grasped(nrp:t_prod, G, S),
    rdf_global_id(nrp:t_hand, G), rdf_global_id(nrp:t_s2, S),
    objects_touch(T, P, nrp:t_s1),
    rdf_global_id(nrp:t_table, T), rdf_global_id(nrp:t_prod, P).

test(grasping_from_projected_episode, [setup(build)]) :-
    rdf_global_id(nrp:t_act, A),
    satisfies_pre(A, soma:'Grasping'),
    satisfies_post(A, soma:'Grasping'),
    interpretation(A, T, _, _), rdf_global_id(soma:'Grasping', T), !.

test(negation_over_all_situations, [setup(build), fail]) :-
    % not touching the table in any terminal situation: t_s1 is terminal too
    rdf_global_id(nrp:t_act, A),
    satisfies_post(A, soma:'PickingUp').

test(head_curies_are_iris) :-
    task_type(T), T == 'http://www.ease-crc.org/ont/SOMA.owl#Grasping', !.

:- end_tests(tasks).
