:- module(query,
    [ holds/3,               % ?S, ?P, ?O
      instance_of/2,         % ?Individual, ?Class
      subclass_of/2,         % ?Class, ?Super
      is_class/1,            % ?Class
      is_individual/1,       % ?Individual
      new_iri/2,             % -IRI, +Class
      kb_iri/2,              % +Term, -IRI
      kb_call/1,             % :Goal
      kb_project/1,          % :Goal
      kb_unproject/1,        % :Goal
      kb_graph/1,            % -Graph
      with_graph/2,          % +Graph, :Goal
      op(1150, xfx, ?>),
      op(1150, xfx, +>),
      op(1150, xfx, ?+>)
    ]).
/** <module> The nrp query layer over SWI-Prolog's triple store

A KnowRob-style query language on library(semweb/rdf11), without ROS or
MongoDB. Terms are written with registered prefixes (`soma:'Grasping'`),
and every predicate expands them at run time, so goals typed at the
console or sent from Python work exactly like compiled ones.

  - holds/3 reads triples, with rdfs:subPropertyOf and owl:inverseOf
    reasoning (rdf_has/3); literal objects come back as plain Prolog
    values (numbers, strings).
  - instance_of/2 and subclass_of/2 follow rdfs:subClassOf transitively.
  - kb_call/1, kb_project/1 and kb_unproject/1 retrieve, assert and
    retract knowledge; a goal may be a list or a conjunction.
  - Rules are written with the seed's operators (Listing 4.3; see
    has_time_interval/3 in neem.pl for a rule with both):

    ```
    object_supported(O, S, Sit) ?+> binary_related(O, S, Sit, ...).
    ```

    `Head ?> Body` defines an ordinary predicate usable with kb_call/1;
    `Head +> Body` makes `kb_project(Head)` assert every holds/3 and
    instance_of/2 of Body (other goals are called); `?+>` does both.

Projected triples go into the graph given by with_graph/2, `user` by
default. Errors: an unknown prefix raises
`existence_error(rdf_prefix, P)`; an unknown class given to
instance_of/2 or subclass_of/2 raises `existence_error(class, IRI)`; an
unknown property given to holds/3 raises `existence_error(property, IRI)`.
*/

:- use_module(library(semweb/rdf11),
              [ rdf/3, rdf_has/3, rdf_reachable/3, rdf_assert/4, rdf_retractall/3,
                rdf_transaction/1, rdf_register_prefix/3, rdf_current_prefix/2,
                rdf_global_id/2,
                op(110, xfx, @), op(650, xfx, ^^)
              ]).
:- use_module(library(semweb/rdf_db), [rdf_is_bnode/1, rdf_current_predicate/1]).
:- use_module(library(apply), [maplist/2, maplist/3]).
:- use_module(library(lists), [member/2]).
:- use_module(library(error), [must_be/2, instantiation_error/1, existence_error/2,
                               domain_error/2]).
:- use_module(library(random), [random_between/3]).
% Imported, not autoloaded: only a meta-predicate known at compile time has its goal
% arguments expanded, so rdf(C, rdf:type, owl:'Class') inside distinct/2 gets full IRIs.
:- use_module(library(solution_sequences), [distinct/2]).

:- rdf_register_prefix(soma, 'http://www.ease-crc.org/ont/SOMA.owl#', [keep(true)]).
:- rdf_register_prefix(dul, 'http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#', [keep(true)]).
:- rdf_register_prefix(nrp, 'http://w3id.org/nrp/robot#', [keep(true)]).
:- rdf_register_prefix(shop, 'http://w3id.org/nrp/shop#', [keep(true)]).
:- rdf_register_prefix(sft, 'http://w3id.org/nrp/surface#', [keep(true)]).

:- meta_predicate
    kb_call(:),
    kb_project(:),
    kb_unproject(:),
    with_graph(+, 0).

:- multifile projectable/2.
:- dynamic projectable/2.          % projectable(Module, Head): Head has a +> rule

		 /*******************************
		 *            IRIs              *
		 *******************************/

%!  kb_iri(+Term, -IRI) is det.
%
%   IRI is the full IRI (an atom) that Term denotes. Term is an atom (taken
%   as it is) or `Prefix:Local` with a registered prefix.
%
%   @error existence_error(rdf_prefix, Prefix) if Prefix is not registered.
%   @error instantiation_error if Term is unbound.

kb_iri(Term, _) :-
    var(Term), !,
    instantiation_error(Term).
kb_iri(Prefix:Local, IRI) :- !,
    must_be(atom, Prefix),
    (   rdf_current_prefix(Prefix, NS)
    ->  atom_concat(NS, Local, IRI)
    ;   existence_error(rdf_prefix, Prefix)
    ).
kb_iri(IRI, IRI) :-
    must_be(atom, IRI).

%   resource(?Term, -Resource): Resource is the expanded Term, or a fresh
%   variable when Term is unbound (then Term is unified with the answer).
resource(Term, Term) :- var(Term), !.
resource(Term, IRI) :- kb_iri(Term, IRI).

%   object_value(?Term, -Object): expand Term as an RDF object: CURIEs
%   become IRIs, other values are rdf11 literal terms.
object_value(Term, Term) :- var(Term), !.
object_value(Prefix:Local, IRI) :- !, kb_iri(Prefix:Local, IRI).
object_value(Term, Term).

%   plain_value(+RDFObject, -Value): literals as plain Prolog values.
plain_value(V^^_, V) :- !.
plain_value(S@_, S) :- !.
plain_value(V, V).

		 /*******************************
		 *           TRIPLES            *
		 *******************************/

%!  holds(?S, ?P, ?O) is nondet.
%
%   The triple `S P O` is in the triple store, or is entailed by
%   rdfs:subPropertyOf or owl:inverseOf. Literal objects are plain Prolog
%   values: `holds(I, soma:hasIntervalBegin, T)` gives `T = 2.1`.
%
%   @error existence_error(property, P) if P is bound to an IRI that no
%   triple uses and no triple declares.

holds(S, P, O) :-
    resource(S, S1),
    resource(P, P1),
    (   atom(P1)
    ->  known_property(P1)
    ;   true
    ),
    (   var(O)
    ->  rdf_has(S1, P1, O1),
        plain_value(O1, O)
    ;   object_value(O, O1),
        rdf_has(S1, P1, O1)
    ).

known_property(P) :-
    (   rdf_current_predicate(P)
    ->  true
    ;   rdf(P, rdf:type, _)
    ->  true
    ;   existence_error(property, P)
    ).

		 /*******************************
		 *           CLASSES            *
		 *******************************/

%!  is_class(?Class) is nondet.
%
%   Class is a named class: declared as owl:Class or rdfs:Class, or used
%   in an rdfs:subClassOf axiom. Blank nodes (restrictions) are no classes
%   here.

is_class(Class) :-
    atom(Class), !,
    (   rdf(Class, rdf:type, owl:'Class')
    ;   rdf(Class, rdf:type, rdfs:'Class')
    ;   rdf(Class, rdfs:subClassOf, _)
    ;   rdf(_, rdfs:subClassOf, Class)
    ), !,
    \+ rdf_is_bnode(Class).
is_class(Class) :-
    distinct(Class,
             (   rdf(Class, rdf:type, owl:'Class')
             ;   rdf(Class, rdf:type, rdfs:'Class')
             )),
    \+ rdf_is_bnode(Class).

%   class_resource(?Term, -Class): expand Term and check it names a class.
class_resource(Term, Class) :-
    resource(Term, Class),
    (   atom(Class), \+ is_class(Class)
    ->  existence_error(class, Class)
    ;   true
    ).

%!  subclass_of(?Class, ?Super) is nondet.
%
%   Class is Super or a direct or indirect rdfs:subClassOf Super (the
%   relation is reflexive and transitive, as in RDFS). Only named classes
%   are enumerated.
%
%   @error existence_error(class, IRI) if a bound argument is no class.

subclass_of(Class, Super) :-
    class_resource(Class, C),
    class_resource(Super, S),
    (   atom(C)
    ->  rdf_reachable(C, rdfs:subClassOf, S)
    ;   atom(S)
    ->  rdf_reachable(C, rdfs:subClassOf, S)
    ;   is_class(C),
        rdf_reachable(C, rdfs:subClassOf, S)
    ),
    \+ rdf_is_bnode(C),
    \+ rdf_is_bnode(S).

%!  instance_of(?Individual, ?Class) is nondet.
%
%   Individual has rdf:type Class or a subclass of Class. With both
%   arguments bound it succeeds at most once.
%
%   @error existence_error(class, IRI) if Class is bound but no class.

instance_of(Individual, Class) :-
    resource(Individual, I),
    class_resource(Class, C),
    (   atom(I), atom(C)
    ->  once(( rdf(I, rdf:type, T), rdf_reachable(T, rdfs:subClassOf, C) ))
    ;   atom(C)
    ->  distinct(I, ( rdf_reachable(T, rdfs:subClassOf, C),
                      rdf(I, rdf:type, T) ))
    ;   distinct(C, ( rdf(I, rdf:type, T),
                      \+ meta_class(T),
                      rdf_reachable(T, rdfs:subClassOf, C),
                      \+ rdf_is_bnode(C) ))
    ).

meta_class(T) :-
    rdf_global_id(owl:'NamedIndividual', T), !.
meta_class(T) :-
    rdf(T, rdfs:subClassOf, C),
    (   rdf_global_id(rdfs:'Class', C)
    ;   rdf_global_id(rdf:'Property', C)
    ), !.
meta_class(T) :-
    rdf_current_prefix(owl, NS), atom_concat(NS, _, T), !.
meta_class(T) :-
    rdf_current_prefix(rdf, NS), atom_concat(NS, _, T), !.
meta_class(T) :-
    rdf_current_prefix(rdfs, NS), atom_concat(NS, _, T).

%!  is_individual(?Individual) is nondet.
%
%   Individual is a named individual: it has an rdf:type that is not a
%   meta class (owl:Class, owl:ObjectProperty, ...), or it is declared
%   owl:NamedIndividual.

is_individual(Term) :-
    nonvar(Term), !,
    kb_iri(Term, I),
    (   rdf(I, rdf:type, owl:'NamedIndividual')
    ->  true
    ;   rdf(I, rdf:type, T), \+ meta_class(T)
    ->  true
    ),
    \+ rdf_is_bnode(I).
is_individual(I) :-
    distinct(I, ( rdf(I, rdf:type, T), \+ meta_class(T), \+ rdf_is_bnode(I) )).

%!  new_iri(-IRI, +Class) is det.
%
%   IRI is a fresh IRI in the namespace of Class, named after it
%   (`soma:'Grasping'` gives `...SOMA.owl#Grasping_Q7R2KXAB`). Nothing is
%   asserted: project instance_of/2 to give it a type.

new_iri(IRI, Class) :-
    kb_iri(Class, C),
    (   sub_atom(C, B, _, A, '#'), A > 0
    ->  sub_atom(C, 0, B1, _, _), B1 is B + 1,
        sub_atom(C, 0, B1, _, NS),
        sub_atom(C, _, A, 0, Name)
    ;   NS = 'http://w3id.org/nrp/robot#', Name = 'Thing'
    ),
    repeat,
    random_suffix(Suffix),
    atomic_list_concat([NS, Name, '_', Suffix], IRI),
    \+ rdf(IRI, _, _),
    !.

random_suffix(Suffix) :-
    length(Codes, 8),
    maplist(random_code, Codes),
    atom_codes(Suffix, Codes).

%   random_code(-Code): a random digit or upper-case letter.
random_code(C) :-
    random_between(0, 35, N),
    (   N < 10 -> C is 0'0 + N ; C is 0'A + N - 10 ).

		 /*******************************
		 *     RETRIEVAL/PROJECTION     *
		 *******************************/

%!  kb_graph(-Graph) is det.
%
%   Graph is the named graph that kb_project/1 asserts into: the one set
%   by the innermost with_graph/2, else `user`.

kb_graph(Graph) :-
    (   nb_current(kb_project_graph, G), G \== []
    ->  Graph = G
    ;   Graph = user
    ).

%!  with_graph(+Graph, :Goal) is semidet.
%
%   Run Goal once with kb_project/1 asserting into Graph.

with_graph(Graph, Goal) :-
    must_be(atom, Graph),
    (   nb_current(kb_project_graph, Old) -> true ; Old = [] ),
    setup_call_cleanup(b_setval(kb_project_graph, Graph),
                       once(Goal),
                       b_setval(kb_project_graph, Old)).

%!  kb_call(:Goal) is nondet.
%
%   Goal (a goal, a conjunction or a list of goals) is true for the
%   current state of the knowledge base.

kb_call(M:Goals) :-
    is_list(Goals), !,
    maplist(kb_call_one(M), Goals).
kb_call(M:Goal) :-
    call(M:Goal).

kb_call_one(M, Goal) :- call(M:Goal).

%!  kb_project(:Goal) is det.
%
%   Assert Goal (a goal, conjunction or list) into the knowledge base, in
%   one transaction: if any part fails or raises, nothing is asserted.
%   Projectable goals are holds/3, instance_of/2 and the heads of `+>`
%   rules; other goals are called (tests, arithmetic, new_iri/2).
%
%   @error domain_error(projectable_goal, G) if G is a non-projectable
%   goal that fails.

kb_project(M:Goal) :-
    rdf_transaction(project(M, Goal)).

project(M, Goals) :-
    is_list(Goals), !,
    forall(member(G, Goals), project(M, G)).
project(M, (A, B)) :- !,
    project(M, A),
    project(M, B).
project(_, holds(S, P, O)) :- !,
    kb_iri(S, S1),
    kb_iri(P, P1),
    must_be(nonvar, O),
    object_value(O, O1),
    kb_graph(G),
    rdf_assert(S1, P1, O1, G).
project(_, instance_of(I, C)) :- !,
    kb_iri(I, I1),
    kb_iri(C, C1),
    kb_graph(G),
    rdf_assert(I1, rdf:type, C1, G).
project(M, Head) :-
    (   projectable(M, Head) -> Def = M ; projectable(Def, Head) ), !,
    (   Def:'$kb_project'(Head)
    ->  true
    ;   domain_error(projectable_goal, Head)
    ).
project(M, Goal) :-
    (   call(M:Goal)
    ->  true
    ;   domain_error(projectable_goal, Goal)
    ).

%!  kb_unproject(:Goal) is det.
%
%   Retract the triples that Goal (holds/3, instance_of/2, a list or a
%   conjunction of them) denotes, from every graph. Unbound arguments
%   match anything.

kb_unproject(M:Goals) :-
    rdf_transaction(unproject(M, Goals)).

unproject(M, Goals) :-
    is_list(Goals), !,
    forall(member(G, Goals), unproject(M, G)).
unproject(M, (A, B)) :- !,
    unproject(M, A),
    unproject(M, B).
unproject(_, holds(S, P, O)) :- !,
    resource(S, S1),
    resource(P, P1),
    object_value(O, O1),
    rdf_retractall(S1, P1, O1).
unproject(_, instance_of(I, C)) :- !,
    resource(I, I1),
    resource(C, C1),
    rdf_retractall(I1, rdf:type, C1).
unproject(_, Goal) :-
    domain_error(unprojectable_goal, Goal).

		 /*******************************
		 *        RULE OPERATORS        *
		 *******************************/

%   Head ?> Body   : Head :- Body
%   Head +> Body   : '$kb_project'(Head) :- kb_project(Body), and the fact
%                    projectable(Module, Head) (multifile) that tells
%                    project/2 which module defines the projection
%   Head ?+> Body  : both
%
%   The generated clauses call only exported predicates of this module
%   (kb_project/1, nested in the caller's transaction); '$kb_project'/1 is
%   the hook this module's expansion defines in the rule's module and
%   project/2 calls there.

system:term_expansion((Head0 ?> Body), Clauses) :-
    prolog_load_context(module, _),
    head_iris(Head0, Head),
    functor(Head, Name, Arity),
    Clauses = [(:- discontiguous(Name/Arity)), (Head :- Body)].
system:term_expansion((Head0 +> Body), Clauses) :-
    prolog_load_context(module, M),
    head_iris(Head0, Head),
    projection_clauses(M, Head, Body, Clauses).
system:term_expansion((Head0 ?+> Body), Clauses) :-
    prolog_load_context(module, M),
    head_iris(Head0, Head),
    functor(Head, Name, Arity),
    projection_clauses(M, Head, Body, Projection),
    Clauses = [(:- discontiguous(Name/Arity)), (Head :- Body)|Projection].

%   head_iris(+Head0, -Head): CURIE arguments of a rule head become IRIs, so
%   `satisfies_pre(A, soma:'Grasping') ?> ...` matches the IRI from the KB.
head_iris(Head0, Head) :-
    Head0 =.. [Name|Args0],
    maplist(head_iri, Args0, Args),
    Head =.. [Name|Args].

head_iri(Arg, IRI) :-
    nonvar(Arg), Arg = Prefix:Local, atom(Prefix), atom(Local),
    rdf_current_prefix(Prefix, _), !,
    kb_iri(Prefix:Local, IRI).
head_iri(Arg, Arg).

projection_clauses(M, Head, Body,
                   [ (:- discontiguous('$kb_project'/1)),
                     query:projectable(M, Generic),
                     ('$kb_project'(Head) :- query:kb_project(M:Body))
                   ]) :-
    functor(Head, Name, Arity),
    functor(Generic, Name, Arity).
