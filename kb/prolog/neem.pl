:- module(neem,
    [ neem_load_json/2,            % +Json, +Graph
      neem_unload/1,               % +Graph
      neem_episode/2,              % ?TraceId, ?Episode
      neem_actions/2,              % +Episode, -Actions
      has_time_interval/3,         % ?Event, ?Begin, ?End
      has_initial_situation/2,     % ?Action, ?Situation
      has_runtime_situation/2,     % ?Action, ?Situation
      has_terminal_situation/2,    % ?Action, ?Situation
      situation_state/2,           % ?Situation, ?State
      binary_related/6,            % ?Thing1, ?Thing2, ?Situation, +DescriptionType, +RoleType1, +RoleType2
      object_grasped/3,            % ?Object, ?Gripper, ?Situation
      object_supported/3,          % ?Supported, ?Supporter, ?Situation
      objects_touch/3,             % ?Object1, ?Object2, ?Situation
      object_contained/3           % ?Contained, ?Container, ?Situation
    ]).
/** <module> NEEMs: demonstrations as episodes of actions, states and situations

A NEEM is built by Python's `nrp.synth.neem` (see there for the model) and
stored by neem_load_json/2 from one JSON document; these predicates read
it, in the style of the seed's Listings 4.4 to 4.6, so that task
definitions can be written over them:

```
?- neem_episode('demo_1', E), neem_actions(E, [A|_]),
   has_initial_situation(A, S), object_supported(O, Basket, S).
```
*/

:- use_module(query, [holds/3, instance_of/2, kb_iri/2, new_iri/2,
                       op(1150, xfx, ?>), op(1150, xfx, +>), op(1150, xfx, ?+>)]).
:- use_module(graphs, [kb_unload/1]).
:- use_module(tf, [tf_replace/3, tf_unload/1]).
:- use_module(library(semweb/rdf11), [rdf_transaction/1]).
% rdf_db:rdf_assert/4 stores rdf_db's literal(...) terms as they are (rdf11's would
% convert them): called qualified, as rdf11 exports an rdf_assert/4 of its own.
:- use_module(library(semweb/rdf_db), []).
:- use_module(library(http/json), [atom_json_term/3]).
:- use_module(library(error), [must_be/2, domain_error/2]).
:- use_module(library(apply), [maplist/2, maplist/3]).
:- use_module(library(lists), [member/2]).
:- use_module(library(pairs), [pairs_values/2]).

%!  neem_load_json(+Json, +Graph) is det.
%
%   Replace the NEEM in Graph by the one in Json, the text of one JSON
%   document as Python's `nrp.synth.neem.neem_document/1` writes it:
%
%   ```
%   {"iris": [IRI, ...],
%    "triples": [[S, P, O], ...],
%    "tracks": [{"thing": I, "t": [T0, ...],
%                "pose": [X0, Y0, Z0, QX0, QY0, QZ0, QW0, X1, ...]}, ...]}
%   ```
%
%   S, P, an IRI O and a track's thing I are indices (from 0) into `iris`;
%   a literal O is `{"literal": Lexical}` (a plain string) or
%   `{"literal": Lexical, "type": DatatypeIndex}`. Triples are stored as
%   they are (rdf_db's `literal(Lexical)` and `literal(type(Type,
%   Lexical))`), tracks in the TF store. All or nothing: the whole document
%   is checked first, the triples replace Graph in one rdf_transaction/1
%   and the tracks replace Graph's with tf_replace/3; on any error the
%   knowledge base, triples and tracks, is unchanged.
%
%   @error type_error(atom, Graph) if Graph is not an atom.
%   @error syntax_error(json(_)) if Json is not JSON.
%   @error domain_error(neem_document, _) if it is not such a document.

neem_load_json(Json, Graph) :-
    must_be(atom, Graph),
    atom_json_term(Json, Document, []),
    neem_document(Document, Triples, Tracks),
    tf_replace(Graph, Tracks,
               rdf_transaction(( kb_unload(Graph),
                                 forall(member(rdf(S, P, O), Triples),
                                        rdf_db:rdf_assert(S, P, O, Graph)) ))).

%   neem_document(+JsonTerm, -Triples, -Tracks): the rdf(S, P, O) terms and
%   track/3 terms of a document read by atom_json_term/3.
neem_document(json(Keys), Triples, Tracks) :-
    memberchk(iris=IriList, Keys), is_list(IriList), maplist(atom, IriList),
    memberchk(triples=TripleList, Keys), is_list(TripleList),
    memberchk(tracks=TrackList, Keys), is_list(TrackList),
    !,
    compound_name_arguments(Iris, iris, IriList),
    maplist(document_triple(Iris), TripleList, Triples),
    maplist(document_track(Iris), TrackList, Tracks).
neem_document(_, _, _) :-
    domain_error(neem_document, 'an object with the lists "iris", "triples" and "tracks"').

document_triple(Iris, Triple, rdf(S, P, O)) :-
    (   Triple = [SI, PI, O0],
        document_iri(Iris, SI, S), document_iri(Iris, PI, P),
        document_object(Iris, O0, O)
    ->  true
    ;   domain_error(neem_document, triple(Triple))
    ).

document_object(Iris, Index, IRI) :-
    integer(Index), !,
    document_iri(Iris, Index, IRI).
document_object(Iris, json(Keys), Literal) :-
    memberchk(literal=Lexical, Keys), atom(Lexical),
    (   memberchk(type=TI, Keys)
    ->  document_iri(Iris, TI, Type), Literal = literal(type(Type, Lexical))
    ;   Literal = literal(Lexical)
    ).

document_iri(Iris, Index, IRI) :-
    integer(Index), Index >= 0,
    Arg is Index + 1,
    arg(Arg, Iris, IRI).

document_track(Iris, Track, track(Thing, Times, Poses)) :-
    (   Track = json(Keys),
        memberchk(thing=TI, Keys), document_iri(Iris, TI, Thing),
        memberchk(t=Ts, Keys), is_list(Ts),
        memberchk(pose=Ps, Keys), is_list(Ps)
    ->  compound_name_arguments(Times, t, Ts),
        compound_name_arguments(Poses, p, Ps)
    ;   domain_error(neem_document, track(Track))
    ).

%!  neem_unload(+Graph) is det.
%
%   Remove the NEEM of Graph: its triples and its TF tracks.

neem_unload(Graph) :-
    kb_unload(Graph),
    tf_unload(Graph).

%!  neem_episode(?TraceId, ?Episode) is nondet.
%
%   Episode is the nrp:Episode of the NEEM made from the trace TraceId.

neem_episode(TraceId, Episode) :-
    instance_of(Episode, nrp:'Episode'),
    holds(Episode, nrp:hasTraceId, Id),
    atom_string(TraceId, Id).

%!  neem_actions(+Episode, -Actions) is det.
%
%   Actions are the constituent actions of Episode (recorded and
%   anonymous) ordered by their start time.
%
%   @error instantiation_error if Episode is unbound.

neem_actions(Episode, Actions) :-
    kb_iri(Episode, E),
    findall(Begin-Act,
            ( holds(E, dul:hasConstituent, Act), has_time_interval(Act, Begin, _) ),
            Pairs),
    keysort(Pairs, Sorted),
    pairs_values(Sorted, Actions).

%!  has_time_interval(?Event, ?Begin, ?End) is nondet.
%
%   Event happened from Begin to End (seconds from the start of the
%   recording). Projectable: `kb_project(has_time_interval(E, 1.0, 2.0))`.

has_time_interval(Event, Begin, End) ?>
    holds(Event, dul:hasTimeInterval, I),
    holds(I, soma:hasIntervalBegin, Begin),
    holds(I, soma:hasIntervalEnd, End).
has_time_interval(Event, Begin, End) +>
    new_iri(I, dul:'TimeInterval'),
    instance_of(I, dul:'TimeInterval'),
    holds(Event, dul:hasTimeInterval, I),
    holds(I, soma:hasIntervalBegin, Begin),
    holds(I, soma:hasIntervalEnd, End).

%!  has_initial_situation(?Action, ?Situation) is nondet.
%!  has_runtime_situation(?Action, ?Situation) is nondet.
%!  has_terminal_situation(?Action, ?Situation) is nondet.
%
%   Situation manifests in a state that is ongoing at the beginning of
%   Action, during all of it, or at its end (seed, section 4.1.2.4). A
%   situation may be all three.

has_initial_situation(Action, Situation) ?>
    transition_of(Action, T),
    holds(T, soma:hasInitialSituation, Situation).

has_runtime_situation(Action, Situation) ?>
    transition_of(Action, T),
    holds(T, nrp:hasRuntimeSituation, Situation).

has_terminal_situation(Action, Situation) ?>
    transition_of(Action, T),
    holds(T, soma:hasTerminalSituation, Situation).

transition_of(Action, Transition) :-
    (   nonvar(Action)
    ->  holds(Transition, nrp:manifestsIn, Action),
        instance_of(Transition, soma:'SituationTransition')
    ;   instance_of(Transition, soma:'SituationTransition'),
        holds(Transition, nrp:manifestsIn, Action)
    ).

%!  situation_state(?Situation, ?State) is nondet.
%
%   Situation manifests in the soma:State State.

situation_state(Situation, State) ?>
    holds(Situation, nrp:manifestsIn, State),
    instance_of(State, soma:'State').

%!  binary_related(?Thing1, ?Thing2, ?Situation, +DescriptionType, +RoleType1, +RoleType2) is nondet.
%
%   In Situation, Thing1 and Thing2 are related by a description of
%   DescriptionType in which Thing1 fills a role of RoleType1 and Thing2 a
%   different binding's role of RoleType2 (SOMA's binding model, seed
%   Listing 4.6). Projectable: asserts a description, two bindings and two
%   role individuals, into the graph of with_graph/2.

binary_related(Thing1, Thing2, Situation, DescriptionType, RoleType1, RoleType2) ?>
    description_binding(Thing1, Situation, Description, Binding1),
    instance_of(Description, DescriptionType),
    holds(Binding1, soma:hasBindingRole, Role1),
    instance_of(Role1, RoleType1),
    holds(Description, soma:hasBinding, Binding2),
    Binding1 \== Binding2,
    holds(Binding2, soma:hasBindingFiller, Thing2),
    holds(Binding2, soma:hasBindingRole, Role2),
    instance_of(Role2, RoleType2).
binary_related(Thing1, Thing2, Situation, DescriptionType, RoleType1, RoleType2) +>
    new_iri(Description, DescriptionType),
    instance_of(Description, DescriptionType),
    holds(Situation, dul:satisfies, Description),
    new_iri(Binding1, soma:'RoleFillerBinding'),
    instance_of(Binding1, soma:'RoleFillerBinding'),
    new_iri(Binding2, soma:'RoleFillerBinding'),
    instance_of(Binding2, soma:'RoleFillerBinding'),
    new_iri(Role1, RoleType1),
    instance_of(Role1, RoleType1),
    new_iri(Role2, RoleType2),
    instance_of(Role2, RoleType2),
    holds(Description, soma:hasBinding, Binding1),
    holds(Description, soma:hasBinding, Binding2),
    holds(Binding1, soma:hasBindingFiller, Thing1),
    holds(Binding1, soma:hasBindingRole, Role1),
    holds(Binding2, soma:hasBindingFiller, Thing2),
    holds(Binding2, soma:hasBindingRole, Role2).

%   description_binding(?Thing, ?Situation, -Description, -Binding): Situation
%   satisfies Description, one of whose bindings has filler Thing; searched
%   from whichever of Thing and Situation is known, so a query about one
%   object does not visit the situations of every NEEM.
description_binding(Thing, Situation, Description, Binding) :-
    (   var(Situation), nonvar(Thing)
    ->  holds(Binding, soma:hasBindingFiller, Thing),
        holds(Description, soma:hasBinding, Binding),
        holds(Situation, dul:satisfies, Description)
    ;   holds(Situation, dul:satisfies, Description),
        holds(Description, soma:hasBinding, Binding),
        holds(Binding, soma:hasBindingFiller, Thing)
    ).

%!  object_grasped(?Object, ?Gripper, ?Situation) is nondet.
%
%   In Situation, Object is held by the agent part Gripper.

object_grasped(Object, Gripper, Situation) ?+>
    binary_related(Object, Gripper, Situation, nrp:'GraspRelation',
                   nrp:'GraspedObject', nrp:'GripperRole').

%!  object_supported(?Supported, ?Supporter, ?Situation) is nondet.
%
%   In Situation, Supported rests on or hangs from Supporter.

object_supported(Supported, Supporter, Situation) ?+>
    binary_related(Supported, Supporter, Situation, nrp:'SupportRelation',
                   nrp:'SupportedObject', nrp:'Supporter'),
    Supported \== Supporter.

%!  objects_touch(?Object1, ?Object2, ?Situation) is nondet.
%
%   In Situation, Object1 and Object2 are in contact (in both orders).

objects_touch(Object1, Object2, Situation) ?+>
    binary_related(Object1, Object2, Situation, nrp:'ContactRelation',
                   nrp:'ConnectedObject', nrp:'ConnectedObject').

%!  object_contained(?Contained, ?Container, ?Situation) is nondet.
%
%   In Situation, Contained is inside Container.

object_contained(Contained, Container, Situation) ?+>
    binary_related(Contained, Container, Situation, nrp:'ContainmentRelation',
                   nrp:'ContainedObject', nrp:'ContainerRole').
