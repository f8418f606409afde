/*  The nrp Prolog console: `nrp console` runs `swipl -q console.pl`.

    Loads the knowledge base and the bundled ontologies (or the real SOMA
    and DUL when NRP_SOMA_DIR is set), prints a banner, and leaves you at
    SWI-Prolog's own toplevel, with its history and line editing.
*/

:- use_module(library(semweb/rdf11)).
:- use_module(nrp).

:- initialization(console_start).

console_start :-
    (   getenv('NRP_SOMA_DIR', Dir)
    ->  nrp_load_ontologies([soma_dir(Dir)])
    ;   nrp_load_ontologies
    ),
    banner.

banner :-
    findall(G-N, kb_loaded(G, N), Graphs),
    format("nrp knowledge base -- graphs: ~w~n", [Graphs]),
    format("  holds(S, P, O)           triples (subproperties, inverses)~n"),
    format("  instance_of(I, C)        subclass_of(C, D)     is_individual(I)~n"),
    format("  kb_call(G)  kb_project(G)  kb_unproject(G)  with_graph(Graph, G)~n"),
    format("  kb_load(File, Graph)  kb_unload(Graph)  kb_loaded(Graph, N)~n"),
    format("  kb_save(File)  kb_restore(File)~n"),
    format("  prefixes: soma dul nrp shop rdf rdfs owl xsd -- e.g. subclass_of(shop:'HealingSalve', C).~n"),
    format("  halt. to leave~n").
