/*  The nrp Prolog console: `nrp console` runs `swipl -q console.pl [Graph=File ...]`.

    Loads the knowledge base and the bundled ontologies (or the real SOMA
    and DUL when NRP_SOMA_DIR is set), then each scene map given on the
    command line as `scene/<name>=<file.ttl>` (nrp console passes every
    scene it checked), prints a banner, and leaves you at SWI-Prolog's own
    toplevel, with its history and line editing (library(editline), from
    Debian's swi-prolog-nox; the banner says so if it is missing).
*/

:- use_module(library(semweb/rdf11)).     % the toplevel's: rdf/3, prefixes, ^^ and @
:- use_module(library(apply), [maplist/3]).
:- use_module(library(error), [domain_error/2]).
:- use_module(nrp).                       % the toplevel's: the whole knowledge base

:- initialization(console_start).

%!  console_start is det.
%
%   Load the ontologies and the scene maps of the command line, print the banner.

console_start :-
    (   getenv('NRP_SOMA_DIR', Dir)
    ->  nrp_load_ontologies([soma_dir(Dir)])
    ;   nrp_load_ontologies
    ),
    current_prolog_flag(argv, Argv),
    maplist(graph_file, Argv, Pairs),
    kb_load_all(Pairs),
    banner,
    line_editing_hint.

%!  line_editing_hint is det.
%
%   On a terminal without library(editline) (Debian: package swi-prolog-nox), say how to get
%   line editing and history; SWI-Prolog's toplevel uses editline by itself when it is there.

line_editing_hint :-
    (   stream_property(user_input, tty(true)),
        \+ exists_source(library(editline)),
        \+ exists_source(library(readline))
    ->  format("  (no line editing or history: install swi-prolog-nox, see scripts/install.sh)~n")
    ;   true
    ).

%!  graph_file(+Arg, -Pair) is det.
%
%   Pair is `File-Graph` of a command-line argument `Graph=File`.
%
%   @error domain_error(graph_file_argument, Arg) if Arg has no `=`.

graph_file(Arg, File-Graph) :-
    (   sub_atom(Arg, Before, _, After, '=')
    ->  sub_atom(Arg, 0, Before, _, Graph),
        sub_atom(Arg, _, After, 0, File)
    ;   domain_error(graph_file_argument, Arg)
    ),
    !.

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
