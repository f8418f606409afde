:- module(graphs,
    [ kb_load/2,             % +File, +Graph
      kb_load_all/1,         % +FileGraphPairs
      kb_unload/1,           % +Graph
      kb_loaded/2,           % ?Graph, ?Triples
      kb_save/1,             % +File
      kb_restore/1           % +File
    ]).
/** <module> Named graphs: loading, unloading and snapshots

Every source of knowledge (an ontology, a NEEM, a scene) lives in its own
named graph, so it can be replaced or dropped as a whole. Graph names are
atoms such as `ontology/nrp`, `neem/<trace id>` or `scene/lab`; projected
knowledge without a graph goes to `user`.

Loading is transactional: a file that fails to parse leaves the knowledge
base exactly as it was, and the error names the file and line.
*/

:- use_module(library(semweb/rdf11), [rdf/3, rdf_transaction/1]).
:- use_module(library(semweb/rdf_db), [rdf_load/2, rdf_unload_graph/1,
                                        rdf_save_db/1, rdf_load_db/1,
                                        rdf_reset_db/0, rdf_graph/1,
                                        rdf_graph_property/2,
                                        rdf_set_predicate/2]).
% Loaded for rdf_load/2 (the Turtle parser) and for saving Turtle; nothing imported.
:- use_module(library(semweb/turtle), []).
:- use_module(library(semweb/rdf_turtle_write), []).
:- use_module(library(error), [must_be/2, existence_error/2, type_error/2, domain_error/2]).
:- use_module(library(apply), [maplist/2]).

%!  kb_load(+File, +Graph) is det.
%
%   Load the RDF file File (Turtle `.ttl`, RDF/XML `.owl`/`.rdf`/`.xml`,
%   N-Triples `.nt`) into the named graph Graph, replacing what Graph held.
%   All or nothing: on any error the knowledge base is unchanged.
%
%   @error existence_error(source_sink, File) if File does not exist.
%   @error syntax_error(Message) with context file(File, Line, Column, _)
%          if File is malformed.

kb_load(File, Graph) :-
    kb_load_all([File-Graph]).

%!  kb_load_all(+Pairs) is det.
%
%   Load every `File-Graph` of Pairs in one transaction: either all load,
%   or none does and the knowledge base is unchanged.

kb_load_all(Pairs) :-
    must_be(list, Pairs),
    maplist(check_source, Pairs),
    rdf_transaction(maplist(load_into_graph, Pairs)),
    sync_inverse_properties.

check_source(File-Graph) :- !,
    must_be(atom, Graph),
    (   exists_file(File)
    ->  true
    ;   existence_error(source_sink, File)
    ).
check_source(Pair) :-
    type_error(file_graph_pair, Pair).

load_into_graph(File-Graph) :-
    file_format(File, Format),
    (   rdf_graph(Graph) -> rdf_unload_graph(Graph) ; true ),
    catch(rdf_load(File, [ graph(Graph), format(Format), on_error(error),
                           silent(true), cache(false), if(true)
                         ]),
          Error,
          rethrow_in_file(File, Error)).

file_format(File, Format) :-
    file_name_extension(_, Ext0, File),
    downcase_atom(Ext0, Ext),
    (   format_of_extension(Ext, Format)
    ->  true
    ;   domain_error(rdf_file_extension, Ext)
    ).

format_of_extension(ttl, turtle).
format_of_extension(owl, xml).
format_of_extension(rdf, xml).
format_of_extension(xml, xml).
format_of_extension(nt, ntriples).

rethrow_in_file(File, error(Formal, stream(_, Line, LinePos, CharNo))) :- !,
    throw(error(Formal, file(File, Line, LinePos, CharNo))).
rethrow_in_file(_, Error) :-
    throw(Error).

%!  kb_unload(+Graph) is det.
%
%   Remove every triple of Graph. Unloading a graph that does not exist
%   does nothing.

kb_unload(Graph) :-
    must_be(atom, Graph),
    (   rdf_graph(Graph) -> rdf_unload_graph(Graph) ; true ).

%   rdf_has/3 follows owl:inverseOf only for predicates marked with
%   rdf_set_predicate/2: mark every inverse pair that is declared.
sync_inverse_properties :-
    forall(rdf(P, owl:inverseOf, Q),
           (   atom(P), atom(Q)
           ->  rdf_set_predicate(P, inverse_of(Q))
           ;   true
           )).

%!  kb_loaded(?Graph, ?Triples) is nondet.
%
%   Graph is a named graph in the knowledge base holding Triples > 0
%   triples.

kb_loaded(Graph, Triples) :-
    rdf_graph(Graph),
    rdf_graph_property(Graph, triples(Triples)),
    Triples > 0.

%!  kb_save(+File) is det.
%
%   Save a snapshot of the whole knowledge base, every graph, to File
%   (SWI-Prolog's fast binary triple format). See kb_restore/1.

kb_save(File) :-
    rdf_save_db(File).

%!  kb_restore(+File) is det.
%
%   Replace the triple store by the snapshot File saved with kb_save/1.
%
%   @error existence_error(source_sink, File) if File does not exist.

kb_restore(File) :-
    (   exists_file(File) -> true ; existence_error(source_sink, File) ),
    rdf_reset_db,
    rdf_load_db(File),
    sync_inverse_properties.
