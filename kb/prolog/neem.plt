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
