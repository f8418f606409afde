:- begin_tests(metatasks, [setup(metatasks_setup), cleanup(kb_unload(mt_test))]).

:- use_module(library(plunit), [begin_tests/2, end_tests/1]).
:- use_module(nrp, [nrp_load_ontologies/0, kb_unload/1, kb_load/2, kb_project/1, kb_unproject/1, with_graph/2,
                    instance_of/2]).
:- use_module(metatasks, [metatask_types/1, metatask_new/2, metatask_type/2, metatask_requirement/3,
                          metatask_parameters/2, metatask_level_parameters/2, role_parameter/3, parameter_info/2, option_candidates/3, tool_candidates/2,
                          material_candidates/1, parameter_value/3, metatask_assert/3, first_subtask/2,
                          successor/3, workflow_steps/2, subtask_grounds/2, mat_to_vel_f/4, process_setting/5,
                          coverage_policy/3, labels/2]).
:- use_module(library(apply), [maplist/3]).
:- use_module(library(semweb/rdf11), [rdf_global_id/2]).

metatasks_setup :-
    nrp_load_ontologies,
    kb_unload(mt_test).

iri(Curie, IRI) :- rdf_global_id(Curie, IRI).

sanding(M) :-
    metatask_new(mt_test, M),
    metatask_assert(mt_test, M, type(sft:'Sanding')).

%   The sequence of subtask types from the first, following successor/3, at most N long.
sequence(M, Seq) :-
    first_subtask(M, S), walk(M, S, 12, Seq).
walk(_, S, 0, [S]) :- !.
walk(M, S, N, [S|Rest]) :-
    (   successor(M, S, Next) -> N1 is N - 1, walk(M, Next, N1, Rest) ; Rest = [] ).

short(IRI, Local) :- sub_atom(IRI, B, _, 0, Local0), sub_atom(IRI, _, 1, _, '#'),
    sub_atom(IRI, B0, 1, _, '#'), B is B0 + 1, Local = Local0, !.

test(types) :-
    metatask_types(Ts),
    iri(sft:'Sanding', S), iri(sft:'Polishing', P),
    memberchk(S, Ts), memberchk(P, Ts).

test(anonymous_until_typed, [fail]) :-
    metatask_new(mt_test, M),
    metatask_type(M, _).

test(requirements) :-
    sanding(M),
    metatask_parameters(M, Ps),
    iri(sft:'CuttingDepth', C), iri(sft:'Finish', F),
    Ps == [C, F],
    iri(sft:'Sander', Sander),
    once(metatask_requirement(M, nrp:hasTool, Sander)),
    metatask_level_parameters(M, [C]).

test(tools_satisfy_the_tbox) :-
    sanding(M),
    tool_candidates(M, Tools),
    iri(sft:'OnRobotSander', A), iri(sft:'MirkaAIROS', B), iri(sft:'ATIDeburringTool', D),
    memberchk(A, Tools), memberchk(B, Tools), \+ memberchk(D, Tools).

test(options_for_the_type) :-
    sanding(M),
    option_candidates(M, sft:'Finish', Os),
    iri(sft:'RoughFinish', R), iri(sft:'FineFinish', F),
    Os == [F, R].

test(polishing_options) :-
    metatask_new(mt_test, M),
    metatask_assert(mt_test, M, type(sft:'Polishing')),
    option_candidates(M, sft:'Finish', Os),
    iri(sft:'GlossFinish', G), iri(sft:'SatinFinish', S),
    Os == [G, S],
    tool_candidates(M, [Tool]), iri(sft:'FoamPolisher', Tool).

test(role_parameters) :-
    sanding(M),
    role_parameter(M, nrp:'RemovalDepth', D), iri(sft:'CuttingDepth', D),
    \+ role_parameter(M, nrp:'LaneOverlap', _),
    metatask_new(mt_test, P),
    metatask_assert(mt_test, P, type(sft:'Polishing')),
    role_parameter(P, nrp:'LaneOverlap', O), iri(sft:'PathOverlap', O),
    \+ role_parameter(P, nrp:'RemovalDepth', _).

test(parameter_info) :-
    parameter_info(sft:'CuttingDepth', info(parameter, Prompt, Unit, Min, _, _)),
    Prompt == "How much material should be removed?", Unit == "mm", Min =:= 0.01.

test(values_replace_older_ones) :-
    sanding(M),
    metatask_assert(mt_test, M, option(sft:'Finish', sft:'RoughFinish')),
    metatask_assert(mt_test, M, option(sft:'Finish', sft:'FineFinish')),
    metatask_assert(mt_test, M, quantity(sft:'CuttingDepth', 0.5)),
    findall(V, parameter_value(M, sft:'Finish', V), Vs),
    iri(sft:'FineFinish', F), Vs == [F],
    parameter_value(M, sft:'CuttingDepth', D), D =:= 0.5.

%   Listing 4.10: without the iterative module, sanding ends after Execute; asserting four
%   succession facts makes it ask whether another run is required and loop while it is.
test(listing_4_10_one_shot_becomes_iterative_by_assertions_only,
     [setup(kb_unload('ontology/surface_iterative')), cleanup(nrp_load_ontologies)]) :-
    sanding(M),
    sequence(M, OneShot), maplist(short, OneShot, Names1),
    Names1 == ['ChooseFinish', 'PathPlanning', 'Simulate', 'Execute'],
    with_graph(mt_test, kb_project([
        holds(sft:'Execute', nrp:succeededBy, sft:'AskFinished'),
        instance_of(sft:'AgainWhileNotDone_test', nrp:'ConditionalSuccession'),
        holds(sft:'AgainWhileNotDone_test', nrp:fromSubtask, sft:'AskFinished'),
        holds(sft:'AgainWhileNotDone_test', nrp:toSubtask, sft:'ChooseFinishAgain'),
        holds(sft:'AgainWhileNotDone_test', nrp:whenParameter, nrp:'DoneFlag'),
        holds(sft:'AgainWhileNotDone_test', nrp:whenValue, nrp:'NotDone'),
        holds(sft:'ChooseFinishAgain', nrp:succeededBy, sft:'PathPlanning')])),
    metatask_assert(mt_test, M, option(nrp:'DoneFlag', nrp:'NotDone')),
    successor(M, sft:'AskFinished', Again), short(Again, 'ChooseFinishAgain'),
    successor(M, Again, Plan), short(Plan, 'PathPlanning'),
    metatask_assert(mt_test, M, option(nrp:'DoneFlag', nrp:'Done')),
    \+ successor(M, sft:'AskFinished', _).

test(the_bundled_module_is_iterative) :-
    sanding(M),
    successor(M, sft:'Execute', Ask), short(Ask, 'AskFinished'),
    \+ successor(M, Ask, _),                      % no done flag yet: nothing follows
    metatask_assert(mt_test, M, option(nrp:'DoneFlag', nrp:'NotDone')),
    successor(M, Ask, Again), short(Again, 'ChooseFinishAgain').

test(workflows) :-
    workflow_steps(sft:'PathPlanning', Steps),
    iri(nrp:'Perceive', P), iri(nrp:'PlanPath', Q), Steps == [P, Q],
    subtask_grounds(sft:'ChooseFinish', F), iri(sft:'Finish', F).

test(mat_to_vel_f_fine_fiberglass) :-
    sanding(M),
    iri('http://w3id.org/nrp/scene/blade#BladeSection_0', W),
    metatask_assert(mt_test, M, workpiece(W)),
    metatask_assert(mt_test, M, material(W, sft:'Fiberglass')),
    metatask_assert(mt_test, M, option(sft:'Finish', sft:'FineFinish')),
    mat_to_vel_f(X, F, V, M),
    iri(sft:'Fiberglass', X), F =:= 10, V =:= 20,
    process_setting(M, _, _, R, S), R =:= 0.0002, iri(sft:'FineFiberglassSanding', S).

test(no_setting_for_wood, [fail]) :-
    sanding(M),
    metatask_assert(mt_test, M, workpiece('http://w3id.org/nrp/scene/blade#Plank_0')),
    metatask_assert(mt_test, M, material('http://w3id.org/nrp/scene/blade#Plank_0', sft:'Wood')),
    metatask_assert(mt_test, M, option(sft:'Finish', sft:'FineFinish')),
    process_setting(M, _, _, _, _).

test(coverage_policy) :-
    sanding(M),
    coverage_policy(M, R, O), iri(nrp:'DefectRegions', R), O =:= 0.5.

test(labels) :-
    labels(sft:'Aluminium', Ws), memberchk("aluminum", Ws), memberchk("aluminium", Ws),
    material_candidates(Ms), iri(sft:'Aluminium', A), memberchk(A, Ms).

test(unknown_fact, [error(domain_error(metatask_fact, colour(red)))]) :-
    metatask_new(mt_test, M),
    metatask_assert(mt_test, M, colour(red)).

:- end_tests(metatasks).
