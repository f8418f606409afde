:- module(metatasks,
    [ metatask_types/1,            % -Types
      metatask_new/2,              % +Graph, ?Metatask
      metatask_type/2,             % +Metatask, -Type
      metatask_requirement/3,      % +MetataskOrType, ?Property, -Class
      metatask_parameters/2,       % +Metatask, -ParameterClasses
      metatask_level_parameters/2, % +Metatask, -ParameterClasses
      role_parameter/3,            % +Metatask, +Role, -ParameterClass
      parameter_info/2,            % +ParameterClass, -Info
      option_candidates/3,         % +Metatask, +ParameterClass, -Options
      tool_candidates/2,           % +Metatask, -Tools
      workpiece_candidates/3,      % +Metatask, +SceneGraph, -Workpieces
      material_candidates/1,       % -Materials
      parameter_value/3,           % +Metatask, ?ParameterClass, -Value
      metatask_assert/3,           % +Graph, +Metatask, +Fact
      first_subtask/2,             % +Metatask, -Subtask
      successor/3,                 % +Metatask, +Subtask, -Next
      workflow_steps/2,            % +Subtask, -Steps
      subtask_grounds/2,           % +Subtask, -ParameterClass
      mat_to_vel_f/4,              % ?Material, -Force, -Velocity, +Metatask
      process_setting/5,           % +Metatask, -Force, -Velocity, -Removal, -Setting
      coverage_policy/3,           % +Metatask, -Region, -Overlap
      labels/2                     % +Term, -Words
    ]).
/** <module> Metatasks: the assistant's knowledge of tasks it grounds by dialogue

The seed's MetaWizard2 (section 4.2.2-4.2.3) over kb/ontologies/metatask.ttl
and its application modules (surface.ttl, surface_iterative.ttl,
polishing.ttl). A metatask starts as an anonymous individual of
nrp:'MetaTask' (metatask_new/2); what the knowledge base cannot infer about
it (its type, parameters, workpiece, tool, the workpiece's material) the
assistant asks, and asserts the answer with metatask_assert/3:

```
?- metatask_new(assist, M), metatask_assert(assist, M, type(sft:'Sanding')),
   metatask_parameters(M, Ps).
Ps = ['http://w3id.org/nrp/surface#CuttingDepth', '...#Finish'].
```

The TBox says what a metatask type needs: OWL restrictions
`someValuesFrom` on dul:hasParameter, nrp:hasTool and nrp:hasWorkpiece
(metatask_requirement/3). Subtasks are chained by successor/3, which reads
the succession knowledge (nrp:firstSubtask, nrp:succeededBy and
nrp:'ConditionalSuccession' individuals that test a parameter's value), so
adding assertions changes the workflow (surface_iterative.ttl, the seed's
Listing 4.10). Expert knowledge of forces and speeds is mat_to_vel_f/4.
*/

:- use_module(query, [holds/3, instance_of/2, subclass_of/2, is_class/1, kb_iri/2, kb_project/1, kb_unproject/1,
                      new_iri/2, with_graph/2]).
:- use_module(library(semweb/rdf11), [rdf/3, rdf/4, rdf_is_bnode/1, rdf_list/2, op(650, xfx, ^^), op(110, xfx, @)]).
:- use_module(library(lists), [member/2]).
:- use_module(library(apply), [include/3]).
:- use_module(library(error), [domain_error/2, must_be/2]).
:- use_module(library(solution_sequences), [distinct/2]).

%!  metatask_types(-Types) is det.
%
%   Types are the metatask types the assistant can ground: the subclasses
%   of nrp:'MetaTask' that name their first subtask, sorted.

metatask_types(Types) :-
    findall(T, ( subclass_of(T, nrp:'MetaTask'), rdf(T, nrp:firstSubtask, _) ), Ts),
    sort(Ts, Types).

%!  metatask_new(+Graph, ?Metatask) is det.
%
%   Metatask is a fresh anonymous individual of nrp:'MetaTask' (or the
%   IRI given, for a session restored), asserted into Graph: nothing else
%   is known about it yet.

metatask_new(Graph, M) :-
    (   var(M) -> new_iri(M, nrp:'MetaTask') ; true ),
    with_graph(Graph, kb_project(instance_of(M, nrp:'MetaTask'))).

%!  metatask_type(+Metatask, -Type) is semidet.
%
%   Type is the most specific asserted metatask type of Metatask; fails
%   while only nrp:'MetaTask' is known (the assistant then asks).

metatask_type(M0, Type) :-
    kb_iri(M0, M),
    kb_iri(nrp:'MetaTask', Top),
    findall(T, ( rdf(M, rdf:type, T), T \== Top, subclass_of(T, Top) ), Ts),
    member(Type, Ts),
    \+ ( member(Other, Ts), Other \== Type, subclass_of(Other, Type) ), !.

%!  metatask_requirement(+MetataskOrType, ?Property, -Class) is nondet.
%
%   The TBox of the metatask's type (or of the type given) requires a
%   Property (dul:hasParameter, nrp:hasTool, nrp:hasWorkpiece) value of
%   Class: an `owl:someValuesFrom` restriction on it or a superclass.

metatask_requirement(M0, Property, Class) :-
    kb_iri(M0, M),
    (   is_class(M), subclass_of(M, nrp:'MetaTask') -> Type = M ; metatask_type(M, Type) ),
    (   var(Property) -> P = Property ; kb_iri(Property, P) ),
    distinct(P-Class,
             ( subclass_of(Type, Super),
               rdf(Super, rdfs:subClassOf, R), rdf_is_bnode(R),
               rdf(R, owl:onProperty, P),
               rdf(R, owl:someValuesFrom, Class) )).

%!  metatask_parameters(+Metatask, -ParameterClasses) is det.
%
%   ParameterClasses are the parameter classes the metatask's type requires
%   (has_parameter(TT, P) of the seed), sorted.

metatask_parameters(M, Ps) :-
    findall(P, metatask_requirement(M, dul:hasParameter, P), Ps0),
    sort(Ps0, Ps).

%!  metatask_level_parameters(+Metatask, -ParameterClasses) is det.
%
%   The required parameters that no subtask grounds (nrp:grounds): the
%   assistant grounds them with the workpiece and tool, before the
%   subtasks start.

metatask_level_parameters(M, Ps) :-
    metatask_parameters(M, All),
    findall(P, ( member(P, All), \+ rdf(_, nrp:grounds, P) ), Ps).

%!  role_parameter(+Metatask, +Role, -ParameterClass) is semidet.
%
%   ParameterClass is the required parameter of the metatask's type that
%   plays Role (a class below nrp:'MetataskParameter', e.g.
%   nrp:'LaneOverlap' or nrp:'RemovalDepth'): it is Role or below it.

role_parameter(M, Role0, P) :-
    kb_iri(Role0, Role),
    metatask_parameters(M, Ps),
    member(P, Ps),
    subclass_of(P, Role), !.

%!  parameter_info(+ParameterClass, -Info) is det.
%
%   Info is `info(Kind, Prompt, Unit, Min, Max, Label)` of a parameter
%   class: Kind `option` or `parameter`; Unit, Min and Max `none` where
%   not given.

parameter_info(P0, info(Kind, Prompt, Unit, Min, Max, Label)) :-
    kb_iri(P0, P),
    annotation(P, nrp:queryKind, none, Kind0), atom_string(Kind, Kind0),
    annotation(P, nrp:prompt, "", Prompt),
    annotation(P, nrp:unit, none, Unit),
    annotation(P, nrp:minValue, none, Min),
    annotation(P, nrp:maxValue, none, Max),
    annotation(P, rdfs:label, "", Label).

annotation(S, P0, Default, Value) :-
    kb_iri(P0, P),
    (   rdf(S, P, O) -> plain(O, Value) ; Value = Default ).

plain(V^^_, V) :- !.
plain(V@_, V) :- !.
plain(V, V).

%!  option_candidates(+Metatask, +ParameterClass, -Options) is det.
%
%   Options are the values an option query about ParameterClass offers:
%   the individuals of its nrp:optionsFrom class that are values for the
%   metatask's type (nrp:valueFor it or a superclass, or for no type), sorted.

option_candidates(M, P0, Options) :-
    kb_iri(P0, P),
    rdf(P, nrp:optionsFrom, Class),
    (   metatask_type(M, Type) -> true ; Type = none ),
    findall(O, ( instance_of(O, Class), value_for(O, Type) ), Os),
    sort(Os, Options).

value_for(O, Type) :-
    (   rdf(O, nrp:valueFor, _)
    ->  Type \== none, rdf(O, nrp:valueFor, T), subclass_of(Type, T), !
    ;   true
    ).

%!  tool_candidates(+Metatask, -Tools) is det.
%
%   Tools are the known tools that satisfy the metatask type's tool
%   restriction (the seed's variable_tool: sanding takes a sft:'Sander').

tool_candidates(M, Tools) :-
    findall(T, ( metatask_requirement(M, nrp:hasTool, C), instance_of(T, C) ), Ts),
    sort(Ts, Tools).

%!  workpiece_candidates(+Metatask, +SceneGraph, -Workpieces) is det.
%
%   Workpieces are the objects of SceneGraph that satisfy the metatask
%   type's workpiece restriction.

workpiece_candidates(M, Graph, Workpieces) :-
    findall(W, ( metatask_requirement(M, nrp:hasWorkpiece, C),
                 rdf(W, rdf:type, _, Graph), instance_of(W, C) ), Ws),
    sort(Ws, Workpieces).

%!  material_candidates(-Materials) is det.
%
%   Materials are the known workpiece materials, sorted.

material_candidates(Materials) :-
    findall(X, instance_of(X, nrp:'WorkpieceMaterial'), Xs),
    sort(Xs, Materials).

%!  parameter_value(+Metatask, ?ParameterClass, -Value) is nondet.
%
%   The metatask's parameter of ParameterClass has Value: an option's IRI
%   (dul:parametrizes) or a number in the parameter's unit
%   (dul:hasParameterDataValue).

parameter_value(M0, P, Value) :-
    kb_iri(M0, M),
    (   var(P) -> true ; kb_iri(P, P1), P1 = PClass ),
    rdf(M, dul:hasParameter, Param),
    rdf(Param, rdf:type, PClass),
    subclass_of(PClass, nrp:'MetataskParameter'),
    (   var(P) -> P = PClass ; true ),
    (   rdf(Param, dul:parametrizes, Value)
    ->  true
    ;   rdf(Param, dul:hasParameterDataValue, V), plain(V, Value)
    ).

%!  metatask_assert(+Graph, +Metatask, +Fact) is det.
%
%   Assert a grounded Fact about Metatask into Graph, replacing an older
%   value of the same parameter. Facts: `type(Class)`,
%   `option(ParameterClass, Value)`, `quantity(ParameterClass, Number)`,
%   `tool(Tool)`, `workpiece(Workpiece)`, `material(Workpiece, Material)`.
%
%   @error domain_error(metatask_fact, Fact) for another term.

metatask_assert(Graph, M0, Fact) :-
    kb_iri(M0, M),
    must_be(atom, Graph),
    fact_goals(M, Fact, Goals),
    with_graph(Graph, kb_project(Goals)).

fact_goals(M, type(C0), [instance_of(M, C)]) :- !, kb_iri(C0, C).
fact_goals(M, option(P0, V0), Goals) :- !,
    kb_iri(P0, P), kb_iri(V0, V),
    forget_parameter(M, P),
    new_iri(Param, P),
    Goals = [instance_of(Param, P), holds(M, dul:hasParameter, Param), holds(Param, dul:parametrizes, V)].
fact_goals(M, quantity(P0, X), Goals) :- !,
    kb_iri(P0, P), must_be(number, X),
    forget_parameter(M, P),
    new_iri(Param, P),
    Goals = [instance_of(Param, P), holds(M, dul:hasParameter, Param), holds(Param, dul:hasParameterDataValue, X)].
fact_goals(M, tool(T0), [holds(M, nrp:hasTool, T)]) :- !,
    kb_iri(T0, T), kb_unproject(holds(M, nrp:hasTool, _)).
fact_goals(M, workpiece(W0), [holds(M, nrp:hasWorkpiece, W)]) :- !,
    kb_iri(W0, W), kb_unproject(holds(M, nrp:hasWorkpiece, _)).
fact_goals(_, material(W0, X0), [holds(W, nrp:hasMaterial, X)]) :- !,
    kb_iri(W0, W), kb_iri(X0, X).
fact_goals(_, Fact, _) :-
    domain_error(metatask_fact, Fact).

forget_parameter(M, P) :-
    forall(( rdf(M, dul:hasParameter, Param), rdf(Param, rdf:type, P) ),
           kb_unproject([holds(M, dul:hasParameter, Param), holds(Param, _, _)])).

%!  first_subtask(+Metatask, -Subtask) is semidet.
%
%   Subtask is the subtask type the metatask's type starts with.

first_subtask(M, Subtask) :-
    metatask_type(M, Type),
    subclass_of(Type, Super),
    rdf(Super, nrp:firstSubtask, Subtask), !.

%!  successor(+Metatask, +Subtask, -Next) is semidet.
%
%   Next is the subtask type that follows Subtask in Metatask: an
%   unconditional nrp:succeededBy, else a nrp:'ConditionalSuccession' from
%   Subtask whose parameter has the required value. Fails at the end of
%   the metatask.

successor(M, S0, Next) :-
    kb_iri(S0, S),
    (   rdf(S, nrp:succeededBy, Next)
    ->  true
    ;   rdf(C, nrp:fromSubtask, S),
        rdf(C, rdf:type, nrp:'ConditionalSuccession'),
        rdf(C, nrp:whenParameter, P),
        rdf(C, nrp:whenValue, V),
        parameter_value(M, P, V),
        rdf(C, nrp:toSubtask, Next)
    ->  true
    ).

%!  workflow_steps(+Subtask, -Steps) is det.
%
%   Steps are the step types of the subtask type's workflow, in order
%   (`[]` without a workflow).

workflow_steps(S0, Steps) :-
    kb_iri(S0, S),
    (   rdf(S, nrp:hasWorkflow, W), rdf(W, nrp:workflowSteps, L)
    ->  rdf_list(L, Steps)
    ;   Steps = []
    ).

%!  subtask_grounds(+Subtask, -ParameterClass) is semidet.
%
%   ParameterClass is the parameter the subtask's asking steps ground.

subtask_grounds(S0, P) :-
    kb_iri(S0, S),
    rdf(S, nrp:grounds, P).

%!  process_setting(+Metatask, -Force, -Velocity, -Removal, -Setting) is semidet.
%
%   Setting is the expert knowledge (a nrp:'ProcessSetting') for the
%   metatask's type (or a superclass), its workpiece's material and the
%   value of one of its parameters: the contact Force (N), tool Velocity
%   (m/s) and material Removal per pass (m, 0 if not given).

process_setting(M0, Force, Velocity, Removal, Setting) :-
    kb_iri(M0, M),
    metatask_type(M, Type),
    rdf(M, nrp:hasWorkpiece, W),
    rdf(W, nrp:hasMaterial, Material),
    rdf(Setting, rdf:type, nrp:'ProcessSetting'),
    rdf(Setting, nrp:forMetatask, T), subclass_of(Type, T),
    rdf(Setting, nrp:forMaterial, Material),
    rdf(Setting, nrp:forValue, V), parameter_value(M, _, V),
    rdf(Setting, nrp:settingForce, F), plain(F, Force),
    rdf(Setting, nrp:settingVelocity, Vel), plain(Vel, Velocity),
    (   rdf(Setting, nrp:removalPerPass, R) -> plain(R, Removal) ; Removal = 0 ), !.

%!  mat_to_vel_f(?Material, -Force, -Velocity, +Metatask) is semidet.
%
%   The seed's predicate: the force (N) and end-effector velocity (mm/s)
%   for the metatask on Material, from process_setting/5.

mat_to_vel_f(Material, Force, Velocity, M) :-
    process_setting(M, Force, V, _, Setting),
    rdf(Setting, nrp:forMaterial, Material),
    Velocity is V * 1000.

%!  coverage_policy(+Metatask, -Region, -Overlap) is det.
%
%   Region is the part of the workpiece the tool path covers
%   (nrp:'DefectRegions' or nrp:'WholeSurface', default the whole
%   surface); Overlap the lane overlap (0..1) of the metatask type's
%   nrp:defaultOverlap, or `none`.

coverage_policy(M, Region, Overlap) :-
    metatask_type(M, Type),
    (   subclass_of(Type, S), rdf(S, nrp:coverageRegion, R0) -> Region = R0
    ;   kb_iri(nrp:'WholeSurface', Region)
    ),
    (   subclass_of(Type, S2), rdf(S2, nrp:defaultOverlap, O0) -> plain(O0, Overlap) ; Overlap = none ).

%!  labels(+Term, -Words) is det.
%
%   Words are the label and synonyms (strings) a user may say for Term.

labels(T0, Words) :-
    kb_iri(T0, T),
    findall(W, ( ( rdf(T, rdfs:label, L) ; rdf(T, nrp:synonym, L) ), plain(L, W0), string_of(W0, W) ), Ws),
    include(nonempty, Ws, Words).

string_of(W0, W) :- ( string(W0) -> W = W0 ; atom_string(W0, W) ).
nonempty(W) :- W \== "".
