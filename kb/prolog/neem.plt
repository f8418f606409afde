:- begin_tests(neem_load_json).
:- use_module(neem, [neem_load_json/2, neem_unload/1]).
:- use_module(graphs, [kb_loaded/2]).
:- use_module(tf, [tf_pose/3, tf_track/4]).
:- use_module(library(semweb/rdf_db), [rdf/4]).
:- use_module(library(aggregate), [aggregate_all/3]).
:- use_module(library(debug), [assertion/1]).

%   A small NEEM document: two triples (an IRI and a typed literal), one
%   two-sample track. Label names the literal, so two documents differ.
doc(Label, Json) :-
    format(atom(Json),
           '{"iris": ["http://ex.org/n#a", "http://ex.org/p", "http://ex.org/n#b", "http://ex.org/d"],
             "triples": [[0, 1, 2], [0, 1, {"literal": "~w"}], [2, 1, {"literal": "1.5", "type": 3}]],
             "tracks": [{"thing": 0, "t": [0.0, 1.0], "pose": [0,0,0,0,0,0,1, 1,0,0,0,0,0,1]}]}',
           [Label]).

state(Graph, state(Triples, Tracks)) :-
    findall(S-P-O, rdf(S, P, O, Graph), T0), msort(T0, Triples),
    findall(track(A, B, C, D), tf_track(A, B, C, D), K0), msort(K0, Tracks).

cleanup(Graph) :- neem_unload(Graph).

test(load, [cleanup(cleanup(g_load))]) :-
    doc(first, Json),
    neem_load_json(Json, g_load),
    kb_loaded(g_load, 3),
    rdf('http://ex.org/n#a', 'http://ex.org/p', literal(first), g_load),
    rdf('http://ex.org/n#b', 'http://ex.org/p', literal(type('http://ex.org/d', '1.5')), g_load),
    tf_pose('http://ex.org/n#a', 0.5, [X|_]),
    X =:= 0.5.

test(replace, [cleanup(cleanup(g_replace))]) :-
    doc(first, First), doc(second, Second),
    neem_load_json(First, g_replace),
    neem_load_json(Second, g_replace),
    kb_loaded(g_replace, 3),
    \+ rdf(_, _, literal(first), g_replace),
    aggregate_all(count, tf_track(_, g_replace, _, _), 1).

%   Every malformed document is refused before anything changes: the old
%   NEEM of the graph, its triples and its track, stay as they were.
test(refused_documents_change_nothing, [cleanup(cleanup(g_bad))]) :-
    doc(first, Good),
    neem_load_json(Good, g_bad),
    state(g_bad, Before),
    forall(bad_document(Bad, Formal),
           ( catch(neem_load_json(Bad, g_bad), error(Got, _), true),
             assertion(subsumes_term(Formal, Got)),
             state(g_bad, After),
             assertion(After == Before) )).

bad_document('{"iris": ["x"], "triples": [[0, 0, 0]], "tracks": [', syntax_error(json(_))).
bad_document('[1, 2]', domain_error(neem_document, _)).
bad_document('{"iris": ["x"], "triples": [[0, 0, 7]], "tracks": []}', domain_error(neem_document, triple(_))).
bad_document('{"iris": ["x"], "triples": [[0, 0, {"value": "v"}]], "tracks": []}', domain_error(neem_document, triple(_))).
bad_document('{"iris": ["x", 3], "triples": [], "tracks": []}', domain_error(neem_document, _)).
bad_document('{"iris": [], "triples": [[0, 0, 0]], "tracks": []}', domain_error(neem_document, triple(_))).
bad_document('{"iris": ["x"], "triples": [[0, 0, 0]], "tracks": [{"thing": 0, "t": [0.0], "pose": [0, 0, 1]}]}',
             domain_error(tf_track, _)).
bad_document('{"iris": ["x"], "triples": [], "tracks": [{"thing": 0, "t": [0.0], "pose": [0,0,0,0,0,0,"1"]}]}',
             domain_error(tf_track, _)).
bad_document('{"iris": ["x"], "triples": [], "tracks": [{"thing": 0, "t": [], "pose": []}]}',
             domain_error(tf_track, _)).
bad_document('{"iris": ["x"], "triples": [], "tracks": [{"thing": 1, "t": [0.0], "pose": [0,0,0,0,0,0,1]}]}',
             domain_error(neem_document, track(_))).

:- end_tests(neem_load_json).

%   The NEEM of a real demonstration (hang_healingsalve_00: the salve is taken
%   out of the basket and hung on mounting bar 2; all its actions are anonymous)
%   as the NEEM builder makes it, with the ontologies its classes come from.
:- begin_tests(neem_demo, [ setup(( nrp_load_ontologies, load_demo_neem(hang_healingsalve_00, _) )),
                            cleanup(unload_demo_neem(hang_healingsalve_00)) ]).
:- use_module(nrp, [nrp_load_ontologies/0]).
:- use_module(neem, [neem_unload/1, neem_episode/2, neem_actions/2,
                     has_time_interval/3, has_initial_situation/2, has_runtime_situation/2,
                     has_terminal_situation/2, situation_state/2, binary_related/6,
                     object_grasped/3, object_supported/3, objects_touch/3,
                     object_contained/3]).
:- use_module(graphs, [kb_loaded/2]).
:- use_module(query, [holds/3, kb_iri/2]).
:- use_module(tf, [tf_pose/3, tf_track/2, tf_track/4]).
:- use_module(conditions, [situation_trace_states/2]).
:- use_module(tests/fixtures, [load_demo_neem/2, unload_demo_neem/1, demo_iri/3]).
:- use_module(library(lists), [nth0/3]).
:- use_module(library(apply), [maplist/3]).
:- use_module(library(yall), [(>>)/4]).
:- use_module(library(aggregate), [aggregate_all/3]).

iri(Local, IRI) :- demo_iri(hang_healingsalve_00, Local, IRI).

graph('neem/hang_healingsalve_s0100').

actions(Actions) :-
    neem_episode(hang_healingsalve_s0100, E),
    neem_actions(E, Actions).

%   The trace ids of the states of Action's situations in Scope, sorted.
scope_states(Scope, Action, Ids) :-
    findall(Id, ( scope(Scope, Action, S), situation_trace_states(S, [Id]) ), Ids0),
    msort(Ids0, Ids).

scope(initial, A, S) :- has_initial_situation(A, S).
scope(runtime, A, S) :- has_runtime_situation(A, S).
scope(terminal, A, S) :- has_terminal_situation(A, S).

test(stored_triples_and_tracks) :-
    graph(G),
    kb_loaded(G, 373),
    aggregate_all(count, tf_track(_, G, _, _), 12).

test(episode) :-
    neem_episode(hang_healingsalve_s0100, E),
    iri('Episode', E),
    findall(Id, ( neem_episode(Id, E2), E2 == E ), Ids),
    Ids == [hang_healingsalve_s0100].

%   Seven anonymous actions fill the timeline between the state changes,
%   in time order.
test(actions_in_time_order) :-
    actions(As),
    numlist_locals(0, 6, 'Action_', Locals),
    maplist(iri, Locals, Expected),
    As == Expected,
    maplist([A, B-E]>>has_time_interval(A, B, E), As, Intervals),
    Intervals == [0.0-2.76667, 2.76667-3.1, 3.1-3.56667, 3.56667-8.2, 8.2-8.36667,
                  8.36667-8.4, 8.4-10.93333].

numlist_locals(I, N, _, []) :- I > N, !.
numlist_locals(I, N, Prefix, [L|Ls]) :-
    atom_concat(Prefix, I, L),
    I1 is I + 1,
    numlist_locals(I1, N, Prefix, Ls).

%   Action_4 (8.2 to 8.36667 s): the grasp (st4) ends at its end, the
%   support by the bar (st6) begins there; the hand (st3) and the bar (st5)
%   touch the salve throughout.
test(situations_of_an_action) :-
    actions(As), nth0(4, As, A4),
    scope_states(initial, A4, Initial), Initial == ["st3", "st4", "st5"],
    scope_states(runtime, A4, Runtime), Runtime == ["st3", "st4", "st5"],
    scope_states(terminal, A4, Terminal), Terminal == ["st3", "st5", "st6"].

test(situation_state) :-
    iri(st4_situation, S), iri(st4, St),
    findall(X, situation_state(S, X), Xs),
    Xs == [St],
    holds(St, nrp:hasTraceId, "st4").

test(relations, [nondet]) :-
    maplist(iri, ['HealingSalve_0', 'Avatar_0_RightHand', 'ShoppingBasket_0', 'ShelfMountingBar_2',
                  st1_situation, st2_situation, st3_situation, st4_situation, st6_situation],
            [Salve, Hand, Basket, Bar, S1, S2, S3, S4, S6]),
    findall(G-S, object_grasped(Salve, G, S), Grasps), Grasps == [Hand-S4],
    findall(X-S, object_supported(Salve, X, S), Supports0), msort(Supports0, Supports),
    msort([Basket-S1, Bar-S6], Supports),
    findall(C-S, object_contained(Salve, C, S), Containments), Containments == [Basket-S2],
    objects_touch(Hand, Salve, S3),                 % in both orders
    objects_touch(Salve, Hand, S3),
    aggregate_all(count, objects_touch(_, _, _), 6).

test(binary_related_roles) :-
    maplist(iri, ['HealingSalve_0', 'ShoppingBasket_0', st2_situation], [Salve, Basket, S2]),
    kb_iri(nrp:'ContainmentRelation', R), kb_iri(nrp:'ContainedObject', Contained),
    kb_iri(nrp:'ContainerRole', Container),
    findall(S, binary_related(Salve, Basket, S, R, Contained, Container), Ss), Ss == [S2],
    \+ binary_related(Salve, Basket, _, R, Container, Contained).

test(features_through_subproperties) :-
    maplist(iri, ['HealingSalve_0', 'HealingSalve_0_hole', 'HealingSalve_0_grasp'], [Salve, Hole, Grasp]),
    findall(F, holds(Salve, nrp:hasFeature, F), Fs0), msort(Fs0, Fs),
    msort([Hole, Grasp], Fs).

%   The salve's track is the trace's: 329 samples, from 0 to 10.93333 s, its
%   quaternions normalised by the trace reader.
test(poses_from_the_trace) :-
    iri('HealingSalve_0', Salve),
    tf_track(Salve, 329),
    tf_pose(Salve, 5.0, P150),
    close_to([-0.09211, 0.12225, 1.04853, -0.70057, -0.05333, 0.05325, 0.7096], P150, 1.0e-5),
    tf_pose(Salve, 5.016665, [X, Y, Z|_]),            % halfway to the next sample
    close_to([-0.091755, 0.12515, 1.048825], [X, Y, Z], 1.0e-9),
    tf_pose(Salve, 10.93333, PEnd),
    close_to([0.0, 0.83408, 1.116, 0.0, 1.0e-5, -0.00833, 0.99997], PEnd, 1.0e-5),
    \+ tf_pose(Salve, 10.94, _),
    \+ tf_pose(Salve, -0.01, _).

close_to(Expected, Got, Tolerance) :-
    maplist(near(Tolerance), Expected, Got).

near(Tolerance, E, G) :-
    abs(E - G) < Tolerance.

%   Last: loading the document again replaces the NEEM with the same one;
%   unloading removes triples and tracks.
test(reload_and_unload) :-
    graph(G),
    load_demo_neem(hang_healingsalve_00, G),
    kb_loaded(G, 373),
    aggregate_all(count, tf_track(_, G, _, _), 12),
    neem_unload(G),
    \+ kb_loaded(G, _),
    \+ tf_track(_, G, _, _),
    load_demo_neem(hang_healingsalve_00, G).

:- end_tests(neem_demo).
