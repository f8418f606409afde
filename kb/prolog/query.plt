:- begin_tests(query, [setup(setup), cleanup(kb_unload(test))]).
:- use_module(nrp, [nrp_load_ontologies/0]).
:- use_module(query, [holds/3, instance_of/2, subclass_of/2, is_class/1, is_individual/1,
                      new_iri/2, kb_call/1, kb_project/1, kb_unproject/1, with_graph/2,
                      op(1150, xfx, ?>), op(1150, xfx, +>)]).
:- use_module(graphs, [kb_unload/1, kb_loaded/2]).
:- use_module(library(semweb/rdf11), [rdf_global_id/2]).
:- use_module(library(lists), [member/2]).
:- use_module(library(occurs), [sub_term/2]).

setup :-
    nrp_load_ontologies,
    kb_unload(test), kb_unload(user).

test(holds_subproperty, [setup(setup), cleanup(kb_unload(test)), true(N == "tcp")]) :-
    with_graph(test, kb_project(holds(nrp:r1, nrp:hasTCPName, "tcp"))),
    holds(nrp:r1, soma:hasNameString, N).

test(holds_literal_plain, [setup(setup), cleanup(kb_unload(test)), true(T =:= 2.5)]) :-
    with_graph(test, kb_project(holds(nrp:i1, soma:hasIntervalBegin, 2.5))),
    holds(nrp:i1, soma:hasIntervalBegin, T).

test(holds_inverse, [setup(setup), cleanup(kb_unload(test))]) :-
    with_graph(test, kb_project(holds(nrp:a, dul:hasPart, nrp:b))),
    holds(nrp:b, dul:isPartOf, nrp:a).

test(holds_unknown_property, [error(existence_error(property, _))]) :-
    holds(_, nrp:noSuchProperty, _).

test(holds_unknown_prefix, [error(existence_error(rdf_prefix, nope))]) :-
    holds(nope:x, _, _).

test(subclass_reflexive) :-
    subclass_of(shop:'HealingSalve', shop:'HealingSalve').

test(subclass_transitive) :-
    subclass_of(shop:'ShelfMountingBar', nrp:'Peg'),
    subclass_of(shop:'ShelfMountingBar', dul:'PhysicalObject').

test(subclass_negative, [fail]) :-
    subclass_of(shop:'Table', nrp:'Peg').

test(subclass_enumerates_supers, [true(Supers == [])]) :-
    findall(S, ( subclass_of(shop:'HealingSalve', S), \+ atom(S) ), Supers).

test(subclass_enumerates_subs, [true(Subs == ['http://w3id.org/nrp/shop#ShelfMountingBar'])]) :-
    findall(S, ( subclass_of(S, nrp:'Hook'), S \== 'http://w3id.org/nrp/robot#Hook' ), Subs).

test(unknown_class, [error(existence_error(class, _))]) :-
    instance_of(_, shop:'NoSuchClass').

test(instance_of, [setup(setup), cleanup(kb_unload(test))]) :-
    with_graph(test, kb_project([ instance_of(shop:'Salve_0', shop:'HealingSalve') ])),
    instance_of(shop:'Salve_0', shop:'Product'),
    instance_of(shop:'Salve_0', dul:'PhysicalObject'),
    \+ instance_of(shop:'Salve_0', nrp:'Peg'),
    findall(I, instance_of(I, shop:'Product'), Is),
    Is == ['http://w3id.org/nrp/shop#Salve_0'],
    findall(C, instance_of(shop:'Salve_0', C), Cs),
    memberchk('http://w3id.org/nrp/shop#HangingProduct', Cs),
    \+ memberchk('http://www.w3.org/2002/07/owl#NamedIndividual', Cs).

test(is_individual, [setup(setup), cleanup(kb_unload(test))]) :-
    with_graph(test, kb_project(instance_of(nrp:x, shop:'Table'))),
    is_individual(nrp:x),
    \+ is_individual(shop:'Table').

test(new_iri, [true(sub_atom(I, 0, _, _, 'http://www.ease-crc.org/ont/SOMA.owl#Grasping_'))]) :-
    new_iri(I, soma:'Grasping').

% Listing 4.2 of the seed: project, call, unproject.
test(listing_4_2, [setup(setup), cleanup(kb_unload(user))]) :-
    kb_project([ holds(nrp:'Object_0', rdf:type, owl:'NamedIndividual'),
                 holds(nrp:'Object_0', rdf:type, shop:'CerealBox') ]),
    findall(T, kb_call(holds(nrp:'Object_0', rdf:type, T)), Ts0),
    msort(Ts0, Ts),
    Ts == ['http://w3id.org/nrp/shop#CerealBox', 'http://www.w3.org/2002/07/owl#NamedIndividual'],
    kb_unproject(holds(nrp:'Object_0', rdf:type, shop:'CerealBox')),
    findall(T, kb_call(holds(nrp:'Object_0', rdf:type, T)), Ts2),
    Ts2 == ['http://www.w3.org/2002/07/owl#NamedIndividual'].

% Listing 4.3: a rule with projection and retrieval.
test_interval(Event, Begin, End) ?>
    holds(Event, dul:hasTimeInterval, I),
    holds(I, soma:hasIntervalBegin, Begin),
    holds(I, soma:hasIntervalEnd, End).
test_interval(Event, Begin, End) +>
    new_iri(I, dul:'TimeInterval'),
    instance_of(I, dul:'TimeInterval'),
    holds(Event, dul:hasTimeInterval, I),
    holds(I, soma:hasIntervalBegin, Begin),
    holds(I, soma:hasIntervalEnd, End).

test(listing_4_3, [setup(setup), cleanup(kb_unload(test)), true(B-E =:= 10.2-11.5)]) :-
    with_graph(test, kb_project(test_interval(nrp:'Event_0', 10.2, 11.5))),
    kb_call(test_interval(nrp:'Event_0', B, E)),
    kb_loaded(test, 4).

test(project_is_atomic, [setup(setup), cleanup(kb_unload(test))]) :-
    catch(with_graph(test, kb_project([ holds(nrp:a, nrp:hasFrameName, "a"),
                                        1 > 2 ])),
          error(domain_error(projectable_goal, _), _), true),
    \+ kb_loaded(test, _).

test(kb_call_list, [setup(setup), cleanup(kb_unload(test))]) :-
    with_graph(test, kb_project(instance_of(nrp:t0, shop:'Table'))),
    kb_call([instance_of(X, shop:'Table'), X \== foo]),
    X == 'http://w3id.org/nrp/robot#t0'.

% Every argument left open: these enumerate (nrp kb import-soma counts is_class(_)).
test(is_class_enumerates, [setup(setup)]) :-
    findall(C, is_class(C), Cs),
    rdf_global_id(shop:'HealingSalve', Salve),
    rdf_global_id(soma:'Grasping', Grasping),
    memberchk(Salve, Cs),
    memberchk(Grasping, Cs),
    \+ ( member(C, Cs), \+ atom(C) ),
    sort(Cs, Unique), length(Cs, N), length(Unique, N).

test(subclass_of_both_unbound, [setup(setup)]) :-
    findall(C-S, subclass_of(C, S), Pairs),
    rdf_global_id(shop:'ShelfMountingBar', Bar),
    rdf_global_id(nrp:'Peg', Peg),
    memberchk(Bar-Peg, Pairs),
    memberchk(Bar-Bar, Pairs).

test(instance_of_both_unbound, [setup(setup), cleanup(kb_unload(test))]) :-
    with_graph(test, kb_project(instance_of(nrp:t0, shop:'Table'))),
    findall(I-C, instance_of(I, C), Pairs),
    rdf_global_id(nrp:t0, T0),
    rdf_global_id(shop:'Table', Table),
    memberchk(T0-Table, Pairs).

test(is_individual_unbound, [setup(setup), cleanup(kb_unload(test))]) :-
    with_graph(test, kb_project(instance_of(nrp:t0, shop:'Table'))),
    findall(I, is_individual(I), Is),
    rdf_global_id(nrp:t0, T0),
    memberchk(T0, Is).

% No triple-store goal of the KB's modules is left with a Prefix:Local argument after
% loading (that happens inside a meta-call the compiler does not know, e.g. an autoloaded
% distinct/2, and rdf11 rejects such an object at run time).
test(rdf_goals_have_expanded_iris, [true(Unexpanded == [])]) :-
    findall(M:Name/Arity-Goal,
            ( member(M, [query, graphs, tf, neem, conditions, tasks, abstraction, grounding, bridge]),
              current_predicate(M:Name/Arity),
              functor(Head, Name, Arity),
              \+ predicate_property(M:Head, imported_from(_)),
              \+ predicate_property(M:Head, foreign),
              catch(clause(M:Head, Body), _, fail),
              sub_term(Goal, Body),
              compound(Goal),
              triple_goal(Goal),
              Goal =.. [_|Args],
              member(Arg, Args),
              nonvar(Arg), Arg = P:L, atom(P), atom(L)
            ),
            Unexpanded0),
    sort(Unexpanded0, Unexpanded).

triple_goal(Goal) :-
    functor(Goal, Name, Arity),
    memberchk(Name/Arity, [rdf/3, rdf/4, rdf_has/3, rdf_has/4, rdf_reachable/3, rdf_reachable/5,
                           rdf_assert/3, rdf_assert/4, rdf_retractall/3, rdf_retractall/4]).

:- end_tests(query).
