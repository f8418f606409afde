:- module(tf,
    [ tf_replace/3,          % +Graph, +Tracks, :Then
      tf_unload/1,           % ?Graph
      tf_pose/3,             % +Thing, +Time, -Pose
      tf_track/2,            % ?Thing, -Samples
      tf_track/4             % ?Thing, ?Graph, -Times, -Poses
    ]).
/** <module> The TF store: timed poses of things, interpolated

Each thing (an agent part or object individual of a NEEM) has one track:
its sample times and poses `[X, Y, Z, QX, QY, QZ, QW]` (metres, unit
quaternion with the scalar last). Between samples a pose is interpolated
linearly in position and spherically (slerp) in orientation; outside the
sampled range it is undefined (tf_pose/3 fails).

Tracks are stored as compound terms, so a lookup is a binary search over
`arg/3`: O(log N) for N samples.
*/

:- use_module(library(error), [must_be/2, domain_error/2]).
:- use_module(library(apply), [maplist/2]).
:- use_module(library(lists), [member/2]).
:- use_module(library(ordsets), [ord_memberchk/2]).
:- use_module(query, [kb_iri/2]).

:- meta_predicate tf_replace(+, +, 0).

:- dynamic track/4.              % track(Thing, Graph, Times, Poses)

%!  tf_replace(+Graph, +Tracks, :Then) is semidet.
%
%   Make Tracks, a list of `track(Thing, t(T0, ...), p(X0, Y0, Z0, QX0,
%   QY0, QZ0, QW0, ...))`, the tracks of Graph, replacing every earlier
%   track of Graph and of the same things, then call Then once. All or
%   nothing: every track is checked before anything changes, and if the
%   replacement or Then raises or fails, the store is restored to what it
%   was and the error is raised again (or tf_replace/3 fails).
%
%   @error type_error(atom, Graph) if Graph is not an atom.
%   @error type_error(list, Tracks) if Tracks is not a list.
%   @error domain_error(tf_track, Track) for a malformed track.

tf_replace(Graph, Tracks, Then) :-
    must_be(atom, Graph),
    must_be(list, Tracks),
    maplist(check_track, Tracks),
    findall(Thing, member(track(Thing, _, _), Tracks), Things0),
    sort(Things0, Things),
    findall(track(T, G, Ts, Ps),
            ( track(T, G, Ts, Ps), ( G == Graph -> true ; ord_memberchk(T, Things) ) ),
            Old),
    catch(( replace_tracks(Graph, Things, Tracks), once(Then) -> Done = true ; Done = false ),
          Error, true),
    (   Done == true, var(Error)
    ->  true
    ;   replace_tracks(Graph, Things, []),
        forall(member(Track, Old), assertz(Track)),
        (   nonvar(Error) -> throw(Error) ; fail )
    ).

check_track(Track) :-
    (   Track = track(Thing, Times, Poses),
        atom(Thing), compound(Times), compound(Poses),
        compound_name_arity(Times, t, N), N > 0,
        compound_name_arity(Poses, p, M), M =:= 7 * N,
        Times =.. [_|Ts], maplist(number, Ts),
        Poses =.. [_|Ps], maplist(number, Ps)
    ->  true
    ;   domain_error(tf_track, Track)
    ).

%   replace_tracks(+Graph, +Things, +Tracks): drop the tracks of Graph and of
%   Things, then store Tracks as Graph's.
replace_tracks(Graph, Things, Tracks) :-
    retractall(track(_, Graph, _, _)),
    forall(member(Thing, Things), retractall(track(Thing, _, _, _))),
    forall(member(track(Thing, Times, Poses), Tracks),
           assertz(track(Thing, Graph, Times, Poses))).

%!  tf_unload(?Graph) is det.
%
%   Drop every track of Graph (of every graph if Graph is unbound).

tf_unload(Graph) :-
    retractall(track(_, Graph, _, _)).

%!  tf_track(?Thing, -Samples) is nondet.
%
%   Thing has a track of Samples samples. A bound Thing is an IRI or a
%   `Prefix:Local` term.
%
%   @error existence_error(rdf_prefix, Prefix) if Thing's prefix is unknown.

tf_track(Thing, Samples) :-
    tf_track(Thing, _, Times, _),
    functor(Times, _, Samples).

%!  tf_track(?Thing, ?Graph, -Times, -Poses) is nondet.
%
%   Thing has the track Times, Poses, stored for Graph: Times is
%   `t(T0, ...)` and Poses `p(X0, Y0, Z0, QX0, QY0, QZ0, QW0, ...)`, as
%   tf_replace/3 took them. A bound Thing is an IRI or a `Prefix:Local`
%   term.
%
%   @error existence_error(rdf_prefix, Prefix) if Thing's prefix is unknown.

tf_track(Thing, Graph, Times, Poses) :-
    (   nonvar(Thing) -> kb_iri(Thing, T) ; T = Thing ),
    track(T, Graph, Times, Poses),
    Thing = T.

%!  tf_pose(+Thing, +Time, -Pose) is semidet.
%
%   Pose is the list `[X, Y, Z, QX, QY, QZ, QW]` of Thing at Time,
%   interpolated between the samples around Time: linearly in position,
%   by slerp (along the shorter arc) in orientation. At a sample time it
%   is that sample. Fails outside the sampled range or when Thing has no
%   track.
%
%   @error instantiation_error if Thing or Time is unbound.
%   @error type_error(number, Time) if Time is no number.
%   @error existence_error(rdf_prefix, Prefix) if Thing's prefix is unknown.

tf_pose(Thing, Time, Pose) :-
    kb_iri(Thing, T),
    must_be(number, Time),
    track(T, _, Times, Poses),
    functor(Times, _, N),
    arg(1, Times, T0), arg(N, Times, TN),
    Time >= T0, Time =< TN,
    (   N =:= 1
    ->  sample(Poses, 1, Pose)
    ;   search(Times, Time, 1, N, I),        % Times[I] =< Time < Times[I+1]
        I1 is I + 1,
        arg(I, Times, Ta), arg(I1, Times, Tb),
        U is (Time - Ta) / (Tb - Ta),
        sample(Poses, I, A), sample(Poses, I1, B),
        interpolate(A, B, U, Pose)
    ).

% search(+Times, +Time, +Lo, +Hi, -I): largest I in Lo..Hi-1 with Times[I] =< Time.
search(_, _, Lo, Hi, Lo) :- Hi - Lo =< 1, !.
search(Times, Time, Lo, Hi, I) :-
    Mid is (Lo + Hi) // 2,
    arg(Mid, Times, TM),
    (   TM =< Time
    ->  search(Times, Time, Mid, Hi, I)
    ;   search(Times, Time, Lo, Mid, I)
    ).

sample(Poses, I, [X, Y, Z, QX, QY, QZ, QW]) :-
    B is (I - 1) * 7,
    B1 is B + 1, B2 is B + 2, B3 is B + 3, B4 is B + 4, B5 is B + 5, B6 is B + 6, B7 is B + 7,
    arg(B1, Poses, X), arg(B2, Poses, Y), arg(B3, Poses, Z),
    arg(B4, Poses, QX), arg(B5, Poses, QY), arg(B6, Poses, QZ), arg(B7, Poses, QW).

interpolate([X1, Y1, Z1|Q1], [X2, Y2, Z2|Q2], U, [X, Y, Z|Q]) :-
    X is X1 + U * (X2 - X1),
    Y is Y1 + U * (Y2 - Y1),
    Z is Z1 + U * (Z2 - Z1),
    slerp(Q1, Q2, U, Q).

%   slerp(+Q1, +Q2, +U, -Q): spherical interpolation along the shorter arc.
slerp([A1, B1, C1, D1], [A2, B2, C2, D2], U, Q) :-
    Dot0 is A1*A2 + B1*B2 + C1*C2 + D1*D2,
    (   Dot0 < 0
    ->  Dot is -Dot0, S = -1.0
    ;   Dot = Dot0, S = 1.0
    ),
    (   Dot > 0.9995
    ->  W1 is 1 - U, W2 is S * U
    ;   Theta is acos(min(1.0, Dot)),
        Sin is sin(Theta),
        W1 is sin((1 - U) * Theta) / Sin,
        W2 is S * sin(U * Theta) / Sin
    ),
    A is W1*A1 + W2*A2, B is W1*B1 + W2*B2, C is W1*C1 + W2*C2, D is W1*D1 + W2*D2,
    Norm is sqrt(A*A + B*B + C*C + D*D),
    QA is A / Norm, QB is B / Norm, QC is C / Norm, QD is D / Norm,
    Q = [QA, QB, QC, QD].
