:- module(nrp,
    [ nrp_load_ontologies/0,
      nrp_load_ontologies/1,     % +Options
      nrp_ontology_graphs/1      % -Graphs
    ]).
/** <module> The nrp knowledge base: loads the query layer and the ontologies

Load this file to get the whole knowledge base:

```
$ swipl kb/prolog/nrp.pl
?- nrp_load_ontologies.
?- instance_of(X, shop:'Product').
```

It re-exports the query layer (query.pl), graph management (graphs.pl),
the TF store (tf.pl), the NEEM predicates (neem.pl) and the
assistant's metatask reasoning (metatasks.pl).
*/

:- reexport(query).
:- reexport(graphs).
:- reexport(tf).
:- reexport(neem).
:- reexport(conditions).
:- reexport(tasks).
:- reexport(abstraction).
:- reexport(grounding).
:- reexport(metatasks).
:- use_module(library(option), [option/2]).
:- use_module(library(lists), [append/2, member/2]).
:- use_module(library(filesex), [directory_file_path/3]).

:- prolog_load_context(directory, Dir),
   directory_file_path(Dir, '../ontologies', OntDir0),
   absolute_file_name(OntDir0, OntDir, [file_type(directory)]),
   asserta(ontology_dir(OntDir)).

%!  nrp_load_ontologies is det.
%!  nrp_load_ontologies(+Options) is det.
%
%   Load the bundled ontologies, each into its own graph: `ontology/upper`
%   (our SOMA/DUL subset), `ontology/nrp`, `ontology/shop`,
%   `ontology/skills` (skill parameter knowledge) and the assistant's
%   `ontology/metatask`, `ontology/surface`, `ontology/surface_iterative`
%   (sanding made iterative) and `ontology/polishing`. Options:
%
%     - soma_dir(+Dir): load Dir/SOMA.owl and Dir/DUL.owl (the real
%       ontologies) into `ontology/soma` and `ontology/dul` instead of the
%       upper module.
%
%   All files load in one transaction: on an error nothing changes.

nrp_load_ontologies :-
    nrp_load_ontologies([]).

nrp_load_ontologies(Options) :-
    ontology_dir(Dir),
    (   option(soma_dir(SomaDir), Options)
    ->  directory_file_path(SomaDir, 'SOMA.owl', Soma),
        directory_file_path(SomaDir, 'DUL.owl', Dul),
        Upper = [Dul-'ontology/dul', Soma-'ontology/soma'],
        kb_unload('ontology/upper')
    ;   directory_file_path(Dir, 'upper.ttl', UpperFile),
        Upper = [UpperFile-'ontology/upper'],
        kb_unload('ontology/soma'),
        kb_unload('ontology/dul')
    ),
    directory_file_path(Dir, 'nrp.ttl', Nrp),
    directory_file_path(Dir, 'shop.ttl', Shop),
    directory_file_path(Dir, 'skills.ttl', Skills),
    findall(File-Graph,
            ( member(Name, [metatask, surface, surface_iterative, polishing]),
              file_name_extension(Name, ttl, Base),
              directory_file_path(Dir, Base, File),
              atom_concat('ontology/', Name, Graph) ),
            Metatasks),
    append([Upper, [Nrp-'ontology/nrp', Shop-'ontology/shop', Skills-'ontology/skills'], Metatasks], Pairs),
    kb_load_all(Pairs).

%!  nrp_ontology_graphs(-Graphs) is det.
%
%   Graphs are the names of the loaded ontology graphs, sorted.

nrp_ontology_graphs(Graphs) :-
    findall(G, ( kb_loaded(G, _), sub_atom(G, 0, _, _, 'ontology/') ), Gs),
    sort(Gs, Graphs).
