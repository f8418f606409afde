:- begin_tests(tf_pose, [cleanup(tf_unload(tf_test))]).
:- use_module(tf, [tf_replace/3, tf_unload/1, tf_pose/3]).
:- use_module(query, [kb_iri/2]).
:- use_module(library(lists), [member/2, numlist/3]).
:- use_module(library(apply), [maplist/3]).
:- use_module(library(yall), [(>>)/4]).

%   Two samples of thing Thing in graph tf_test, at T0 and T1: at rest at
%   the origin, then at P1 = [X, Y, Z] with the orientation Q1.
two_samples(Thing, T0, T1, [X, Y, Z], [QX, QY, QZ, QW]) :-
    tf_replace(tf_test, [track(Thing, t(T0, T1), p(0,0,0, 0,0,0,1, X,Y,Z, QX,QY,QZ,QW))], true).

close_to(Expected, Got) :-
    maplist([E, G]>>(abs(E - G) < 1.0e-9), Expected, Got).

%   A quarter turn about z: [0, 0, sin 45°, cos 45°].
quarter_turn([0.0, 0.0, S, S]) :- S is sqrt(0.5).

test(samples_at_their_times) :-
    quarter_turn(Q),
    two_samples(a, 1.0, 3.0, [2.0, 4.0, -2.0], Q),
    tf_pose(a, 1.0, P0), close_to([0, 0, 0, 0, 0, 0, 1], P0),
    tf_pose(a, 3.0, P1), close_to([2.0, 4.0, -2.0|Q], P1).

test(position_is_linear) :-
    quarter_turn(Q),
    two_samples(a, 1.0, 3.0, [2.0, 4.0, -2.0], Q),
    tf_pose(a, 1.5, [X, Y, Z|_]),
    close_to([0.5, 1.0, -0.5], [X, Y, Z]).

%   A quarter of the way through a quarter turn is a turn of 22.5°: slerp,
%   not the normalised linear blend (which gives 0.18736 0.98229).
test(orientation_is_slerp) :-
    quarter_turn(Q),
    two_samples(a, 0.0, 1.0, [0.0, 0.0, 0.0], Q),
    tf_pose(a, 0.25, [_, _, _|R]),
    A is 22.5 / 2 * pi / 180,
    S is sin(A), C is cos(A),
    close_to([0.0, 0.0, S, C], R).

%   -Q is the same rotation as Q: slerp takes the shorter arc, so the
%   quarter-way pose is the same 22.5° turn (with the sign of the start).
test(slerp_takes_the_shorter_arc) :-
    quarter_turn([QX, QY, QZ, QW]),
    maplist([V, N]>>(N is -V), [QX, QY, QZ, QW], Negated),
    two_samples(a, 0.0, 1.0, [0.0, 0.0, 0.0], Negated),
    tf_pose(a, 0.25, [_, _, _|R]),
    A is 22.5 / 2 * pi / 180,
    S is sin(A), C is cos(A),
    close_to([0.0, 0.0, S, C], R).

%   Nearly equal orientations (dot product above 0.9995) are blended
%   linearly and normalised: still a unit quaternion, between the two.
test(nearly_equal_orientations) :-
    A is 0.01 / 2,
    S is sin(A), C is cos(A),
    two_samples(a, 0.0, 1.0, [0.0, 0.0, 0.0], [0.0, 0.0, S, C]),
    tf_pose(a, 0.5, [_, _, _, QX, QY, QZ, QW]),
    Norm is sqrt(QX*QX + QY*QY + QZ*QZ + QW*QW),
    abs(Norm - 1.0) < 1.0e-12,
    abs(QZ - sin(0.005 / 2)) < 1.0e-6.

test(outside_the_sampled_range_fails) :-
    quarter_turn(Q),
    two_samples(a, 1.0, 3.0, [2.0, 4.0, -2.0], Q),
    \+ tf_pose(a, 0.999, _),
    \+ tf_pose(a, 3.001, _),
    \+ tf_pose(no_such_thing, 2.0, _).

test(one_sample_is_defined_at_its_time_only) :-
    tf_replace(tf_test, [track(a, t(2.0), p(1,2,3, 0,0,0,1))], true),
    tf_pose(a, 2.0, P), P == [1, 2, 3, 0, 0, 0, 1],
    \+ tf_pose(a, 2.0001, _),
    \+ tf_pose(a, 1.9999, _).

%   Binary search over 1000 unevenly spaced samples whose x is the time.
test(many_samples_binary_search) :-
    numlist(0, 999, Is),
    maplist([I, Time]>>(Time is I * I / 1000.0), Is, Ts),
    foldl_poses(Ts, Ps),
    Times =.. [t|Ts], Poses =.. [p|Ps],
    tf_replace(tf_test, [track(a, Times, Poses)], true),
    forall(member(T, [0.0, 0.0005, 1.0, 17.3, 500.25, 997.002, 998.001]),
           ( tf_pose(a, T, [X|_]), abs(X - T) < 1.0e-9 )),
    \+ tf_pose(a, 998.0011, _).

foldl_poses([], []).
foldl_poses([T|Ts], [T, 0, 0, 0, 0, 0, 1|Ps]) :-
    foldl_poses(Ts, Ps).

test(prefixed_thing) :-
    kb_iri(nrp:tf_test_thing, IRI),
    tf_replace(tf_test, [track(IRI, t(0.0, 1.0), p(0,0,0,0,0,0,1, 1,0,0,0,0,0,1))], true),
    tf_pose(nrp:tf_test_thing, 0.5, [X|_]),
    X =:= 0.5.

test(unbound_time, [error(instantiation_error)]) :-
    tf_pose(a, _, _).

test(time_not_a_number, [error(type_error(number, noon))]) :-
    tf_pose(a, noon, _).

test(unknown_prefix, [error(existence_error(rdf_prefix, nope))]) :-
    tf_pose(nope:a, 0.0, _).

:- end_tests(tf_pose).

:- begin_tests(tf_replace, [cleanup(forall(member(G, [tf_g1, tf_g2, tf_g3]), tf_unload(G)))]).
:- use_module(tf, [tf_replace/3, tf_unload/1, tf_pose/3, tf_track/2, tf_track/4]).
:- use_module(library(lists), [member/2]).
:- use_module(library(debug), [assertion/1]).

track(Thing, X, track(Thing, t(0.0, 1.0), p(X,0,0,0,0,0,1, X,0,0,0,0,0,1))).

%   The store's tracks of the test graphs, as a sorted list.
tracks(Tracks) :-
    findall(track(A, G, T, P), ( member(G, [tf_g1, tf_g2, tf_g3]), tf_track(A, G, T, P) ), T0),
    msort(T0, Tracks).

unload :-
    forall(member(G, [tf_g1, tf_g2, tf_g3]), tf_unload(G)).

test(replaces_graph_and_things, [cleanup(unload)]) :-
    track(a, 1, A1), track(b, 1, B1), track(a, 2, A2), track(c, 2, C2),
    tf_replace(tf_g1, [A1, B1], true),
    tf_replace(tf_g2, [A2, C2], true),          % a moves to tf_g2; b stays in tf_g1
    tf_pose(a, 0.5, [2.0|_]),
    tf_track(b, tf_g1, _, _),
    tf_track(c, tf_g2, _, _),
    \+ tf_track(a, tf_g1, _, _).

test(replacing_a_graph_drops_its_old_tracks, [cleanup(unload)]) :-
    track(a, 1, A1), track(b, 1, B1), track(c, 1, C1),
    tf_replace(tf_g1, [A1, B1], true),
    tf_replace(tf_g1, [C1], true),
    tracks(Tracks),
    Tracks = [track(c, tf_g1, _, _)],
    tf_replace(tf_g1, [], true),
    tracks([]).

%   When what follows the replacement raises or fails, the store is
%   restored: the tracks of the graph and those of the same things in
%   other graphs.
test(then_raises_or_fails_restores, [cleanup(unload)]) :-
    track(a, 1, A1), track(b, 1, B1), track(a, 3, A3), track(d, 3, D3),
    tf_replace(tf_g1, [A1], true),
    tf_replace(tf_g3, [B1], true),
    tracks(Before),
    catch(tf_replace(tf_g3, [A3, D3], throw(oops)), oops, true),
    tracks(AfterRaise),
    assertion(AfterRaise == Before),
    \+ tf_replace(tf_g3, [A3, D3], fail),
    tracks(AfterFail),
    assertion(AfterFail == Before),
    tf_pose(a, 0.5, [X|_]),
    X =:= 1.

%   Then runs once, after the replacement: it sees the new tracks.
test(then_sees_the_new_tracks_once, [cleanup(unload)]) :-
    track(a, 1, A1), track(a, 5, A5),
    tf_replace(tf_g1, [A1], true),
    findall(X, tf_replace(tf_g1, [A5], ( member(_, [1, 2, 3]), tf_pose(a, 0.5, [X|_]) )), Xs),
    Xs = [X5],
    X5 =:= 5.

test(malformed_track, [error(domain_error(tf_track, track(a, t(0.0), p(1, 2))))]) :-
    tf_replace(tf_g1, [track(a, t(0.0), p(1, 2))], true).

%   A malformed track anywhere in the list: nothing changes, the good
%   tracks before it are not stored either.
test(malformed_track_changes_nothing, [cleanup(unload)]) :-
    track(a, 1, A1), track(b, 2, B2),
    tf_replace(tf_g1, [A1], true),
    tracks(Before),
    catch(tf_replace(tf_g1, [B2, track(c, t(0.0, 1.0), p(0,0,0,0,0,0,1))], true),
          error(domain_error(tf_track, _), _), true),
    tracks(After),
    assertion(After == Before),
    \+ tf_track(b, _).

test(graph_must_be_an_atom, [error(type_error(atom, "g"))]) :-
    tf_replace("g", [], true).

test(track_counts, [cleanup(unload)]) :-
    track(a, 1, A1),
    tf_replace(tf_g2, [A1, track(e, t(0.0, 1.0, 2.0), p(0,0,0,0,0,0,1, 0,0,0,0,0,0,1, 0,0,0,0,0,0,1))], true),
    findall(T-N, ( member(T, [a, e]), tf_track(T, N) ), Counts),
    Counts == [a-2, e-3],
    tf_track(e, G, Times, _),
    G == tf_g2,
    Times == t(0.0, 1.0, 2.0).

test(unload_drops_one_graph, [cleanup(unload)]) :-
    track(a, 1, A1), track(b, 1, B1),
    tf_replace(tf_g1, [A1], true),
    tf_replace(tf_g2, [B1], true),
    tf_unload(tf_g1),
    \+ tf_track(a, _),
    tf_track(b, 2).

:- end_tests(tf_replace).
