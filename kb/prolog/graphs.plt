:- begin_tests(graphs).
:- use_module(graphs, [kb_load/2, kb_load_all/1, kb_unload/1, kb_loaded/2, kb_save/1, kb_restore/1]).
:- use_module(library(semweb/rdf11), [rdf/3]).
:- use_module(library(aggregate), [aggregate_all/3]).

tmp_ttl(Text, File) :-
    tmp_file_stream(text, File0, S), close(S),
    atom_concat(File0, '.ttl', File),
    setup_call_cleanup(open(File, write, Out), write(Out, Text), close(Out)).

triple_count(N) :- aggregate_all(count, rdf(_, _, _), N).

test(load_unload) :-
    tmp_ttl("@prefix ex: <http://example.org/> .\nex:a ex:p ex:b .\nex:a ex:p ex:c .\n", F),
    kb_load(F, g1),
    kb_loaded(g1, 2),
    kb_load(F, g1),                     % reloading replaces
    kb_loaded(g1, 2),
    kb_unload(g1),
    \+ kb_loaded(g1, _).

test(malformed_leaves_kb_unchanged) :-
    tmp_ttl("@prefix ex: <http://example.org/> .\nex:a ex:p ex:b .\n", Good),
    tmp_ttl("@prefix ex: <http://example.org/> .\nex:a ex:p ex:b .\nex:c ex:p\n ex:d ex:e .\n", Bad),
    kb_load(Good, g2),
    triple_count(N0),
    catch(kb_load_all([Good-g3, Bad-g2]), E, true),
    E = error(syntax_error(_), file(Bad, 4, _, _)),
    triple_count(N0),
    kb_loaded(g2, 1),
    \+ kb_loaded(g3, _),
    kb_unload(g2).

test(missing_file, [error(existence_error(source_sink, '/no/such/file.ttl'))]) :-
    kb_load('/no/such/file.ttl', g4).

test(snapshot_round_trip) :-
    tmp_ttl("@prefix ex: <http://example.org/> .\nex:a ex:p ex:b .\nex:a ex:q ex:c .\n", F),
    kb_load(F, g5),
    findall(G-N, kb_loaded(G, N), Before0), msort(Before0, Before),
    tmp_file(snapshot, Snap),
    kb_save(Snap),
    kb_unload(g5),
    kb_restore(Snap),
    findall(G-N, kb_loaded(G, N), After0), msort(After0, After),
    Before == After,
    rdf('http://example.org/a', 'http://example.org/q', 'http://example.org/c'),
    kb_unload(g5).

:- end_tests(graphs).
