:- module(fixtures,
    [ demo_neem/2,              % ?Demo, ?TraceId
      load_demo_neem/2,         % +Demo, -Graph
      unload_demo_neem/1,       % +Demo
      demo_iri/3,               % +Demo, +Local, -IRI
      load_scene_map/2          % +Scene, -Graph
    ]).
/** <module> Real inputs for the plunit suites: demonstration NEEMs and scene maps

The NEEM documents beside this file (`<demo>.neem.json`) were made once
from the bundled demonstrations by the project's own NEEM builder, exactly
as `nrp neem ingest` hands them to neem_load_json/2 (see README.md here):

```
.venv/bin/python -c "from nrp.synth.trace import read_trace; \
    from nrp.synth.neem import neem_document; import sys; \
    sys.stdout.write(neem_document(read_trace(sys.argv[1])))" \
    examples/demos/hang_healingsalve_00.json > kb/prolog/tests/hang_healingsalve_00.neem.json
```

Scene maps are read from `sim/scenes/<scene>.ttl`, as `load_scene` does
after checking them against their MJCF.
*/

:- use_module('../neem', [neem_load_json/2, neem_unload/1]).
:- use_module('../graphs', [kb_load/2, kb_unload/1]).
:- use_module(library(readutil), [read_file_to_string/3]).
:- use_module(library(filesex), [directory_file_path/3]).
:- use_module(library(error), [existence_error/2]).

%!  demo_neem(?Demo, ?TraceId) is nondet.
%
%   The fixture NEEM `Demo.neem.json` was made from the demonstration
%   `examples/demos/[special/]Demo.json`, whose trace id is TraceId.

demo_neem(hang_healingsalve_00, hang_healingsalve_s0100).
demo_neem(hang_glitch_healingsalve_00, hang_glitch_healingsalve_s1000).

%!  load_demo_neem(+Demo, -Graph) is det.
%
%   Load the NEEM of the fixture Demo into Graph, `neem/<trace id>` (as
%   `nrp neem ingest` does), replacing what was there.
%
%   @error existence_error(demo_neem, Demo) for an unknown fixture.

load_demo_neem(Demo, Graph) :-
    demo_graph(Demo, Graph),
    atom_concat(Demo, '.neem.json', Name),
    fixture_path(Name, File),
    read_file_to_string(File, Text, [encoding(utf8)]),
    atom_string(Json, Text),
    neem_load_json(Json, Graph).

%!  unload_demo_neem(+Demo) is det.
%
%   Remove the NEEM of the fixture Demo, its TF tracks and the task
%   individuals abstraction made from it (graph `abstraction/<trace id>`).
%
%   @error existence_error(demo_neem, Demo) for an unknown fixture.

unload_demo_neem(Demo) :-
    demo_graph(Demo, Graph),
    demo_neem(Demo, Id),
    neem_unload(Graph),
    atom_concat('abstraction/', Id, Abstraction),
    kb_unload(Abstraction).

%!  demo_iri(+Demo, +Local, -IRI) is det.
%
%   IRI is the individual Local (a trace id such as `HealingSalve_0`, or a
%   NEEM node such as `Action_3` or `st4_situation`) of Demo's NEEM.
%
%   @error existence_error(demo_neem, Demo) for an unknown fixture.

demo_iri(Demo, Local, IRI) :-
    demo_id(Demo, Id),
    atomic_list_concat(['http://w3id.org/nrp/neem/', Id, '#', Local], IRI).

%!  load_scene_map(+Scene, -Graph) is det.
%
%   Load the semantic map `sim/scenes/Scene.ttl` into Graph, `scene/<Scene>`.

load_scene_map(Scene, Graph) :-
    atom_concat('scene/', Scene, Graph),
    atom_concat(Scene, '.ttl', Name),
    fixture_path('../../../sim/scenes', Dir0),
    directory_file_path(Dir0, Name, File0),
    absolute_file_name(File0, File, [access(read)]),
    kb_load(File, Graph).

demo_id(Demo, Id) :-
    (   demo_neem(Demo, Id0)
    ->  Id = Id0
    ;   existence_error(demo_neem, Demo)
    ).

demo_graph(Demo, Graph) :-
    demo_id(Demo, Id),
    atom_concat('neem/', Id, Graph).

fixture_path(Name, Path) :-
    module_property(fixtures, file(File)),
    file_directory_name(File, Dir),
    directory_file_path(Dir, Name, Path).
