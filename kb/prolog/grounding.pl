:- module(grounding,
    [ relaxation_levels/2,     % +Class, -Levels
      designate/5,             % +SceneGraph, +DemoType, +Requirements, -Object, -Relaxation
      assign_objects/3,        % +SceneGraph, +Designators, -Assignment
      skill_parameter/4        % +TaskType, +SkillType, +Name, -Value
    ]).
/** <module> Grounding object designators in a scene, and skill knowledge

The demonstration happened in one environment; the program runs in another.
An object designator names a demonstrated object's type and what the task
needs of it (requirements); it is resolved against the scene's semantic map
(graph `scene/<name>`) by type, and when no object of the demonstrated type
exists the type is relaxed along the class hierarchy, most specific first:

```
?- designate('scene/lab', shop:'HangingDummy', [feature(nrp:'Hole')], O, R).
O = '.../scene/lab#HealingSalve_0',
R = relaxation('...#HangingDummy', '...#HangingProduct', 1).
```

Requirements: `type(Class)` (must be an instance of Class), `any_type(Classes)`
(of one of them), `not_type(Class)`, `feature(Class)` (must have a feature of
Class). assign_objects/3 resolves
several designators at once, each to a different object, lazily on
backtracking: the order in which the grounder (Python) tries them.
*/

:- use_module(query, [holds/3, instance_of/2, subclass_of/2, kb_iri/2]).
:- use_module(library(semweb/rdf11), [rdf/3, rdf/4, rdf_is_bnode/1, rdf_global_id/2,
                                      op(650, xfx, ^^)]).
:- use_module(library(lists), [member/2, append/3, nth0/3]).
:- use_module(library(apply), [maplist/2, maplist/3]).
:- use_module(library(solution_sequences), [distinct/2]).

%!  relaxation_levels(+Class, -Levels) is det.
%
%   Levels is `[[Class], Parents, Grandparents, ...]`: the named
%   superclasses of Class by their distance from it (breadth first, each
%   class at its shortest distance, sorted within a level).
%
%   @error existence_error(rdf_prefix, Prefix) if Class's prefix is unknown.

relaxation_levels(Class0, Levels) :-
    kb_iri(Class0, Class),
    levels([Class], [Class], Levels).

levels([], _, []) :- !.
levels(Level, Seen, [Level|Levels]) :-
    findall(S, ( member(C, Level), rdf(C, rdfs:subClassOf, S), atom(S), \+ rdf_is_bnode(S),
                 \+ memberchk(S, Seen) ), Ss),
    sort(Ss, Next),
    append(Seen, Next, Seen1),
    levels(Next, Seen1, Levels).

%!  designate(+SceneGraph, +DemoType, +Requirements, -Object, -Relaxation) is nondet.
%
%   Object is an individual of the scene that can stand for a demonstrated
%   object of DemoType: an instance of DemoType or, failing that, of its
%   nearest superclasses, meeting Requirements. Relaxation is
%   `relaxation(DemoType, Via, Steps)`: Object was found as an instance of
%   Via, Steps levels above DemoType (0: no relaxation). Most specific first;
%   within a level by IRI; each object once. Relaxation stops before the
%   generic classes (dul:DesignedArtifact, dul:PhysicalObject and above: an
%   object is never relaxed onto a thing of another kind), and features
%   (soma:RelevantPart individuals) are never designated.
%
%   @error existence_error(rdf_prefix, Prefix) if DemoType's prefix is unknown.
%   @error existence_error(class, IRI) if a requirement names no class.

designate(Graph, DemoType, Reqs, Object, relaxation(Type, Via, Steps)) :-
    kb_iri(DemoType, Type),
    relaxation_levels(Type, Levels),
    distinct(Object,
             ( nth0(Steps, Levels, Classes),
               member(Via, Classes),
               \+ generic_class(Via),
               scene_individuals(Graph, Individuals),
               member(Object, Individuals),
               instance_of(Object, Via),
               maplist(meets(Object), Reqs) )).

%   Relaxing to these would match anything: stop before them. That
%   includes dul:DesignedArtifact, whose subclasses are the kinds of things
%   a task handles (products, pegs and hooks, containers, furniture,
%   placement surfaces): relaxing across them would map a product onto a
%   bar or a board, or a bar onto a basket.
generic_class(C) :-
    member(G, [dul:'Entity', dul:'Object', dul:'PhysicalObject', dul:'PhysicalArtifact',
               dul:'DesignedArtifact', dul:'PhysicalBody', dul:'Agent', owl:'Thing']),
    rdf_global_id(G, C), !.

scene_individuals(Graph, Individuals) :-
    findall(I, ( rdf(I, rdf:type, T, Graph), T \== 'http://www.w3.org/2002/07/owl#NamedIndividual',
                 T \== 'http://www.w3.org/2002/07/owl#Ontology',
                 \+ instance_of(I, soma:'RelevantPart') ), Is),
    sort(Is, Individuals).

meets(O, type(C)) :- instance_of(O, C).
meets(O, any_type(Cs)) :- member(C, Cs), instance_of(O, C), !.
meets(O, not_type(C)) :- \+ instance_of(O, C).
meets(O, feature(C)) :- holds(O, nrp:hasFeature, F), instance_of(F, C), !.

%!  assign_objects(+SceneGraph, +Designators, -Assignment) is nondet.
%
%   Designators is a list of `d(Key, DemoType, Requirements)`; Assignment
%   is a list of `Key-a(Object, Relaxation)`. Two demonstrated objects may
%   map to one scene object (picked from a table and placed on another, in a
%   scene with one table). Enumerated lazily, the first designator varying
%   slowest.

assign_objects(Graph, Designators, Assignment) :-
    maplist(assign_one(Graph), Designators, Assignment).

assign_one(Graph, d(Key, Type, Reqs), Key-a(O, R)) :-
    designate(Graph, Type, Reqs, O, R).

%!  skill_parameter(+TaskType, +SkillType, +Name, -Value) is semidet.
%
%   The knowledge base's value for parameter Name of skill type SkillType
%   (a primitive task class, e.g. nrp:'MoveLinearRelativeContact') when
%   grounding a task of TaskType: a setting for TaskType (or one of its
%   superclasses) wins over one for any task. Among the settings for
%   TaskType and its superclasses the first stored wins, not the most
%   specific (grounding.plt: skill_parameter_most_specific_setting, fixme).
%
%   @error existence_error(rdf_prefix, Prefix) if a prefix is unknown.

skill_parameter(TaskType0, Skill0, Name, Value) :-
    kb_iri(TaskType0, TaskType), kb_iri(Skill0, Skill),
    atom_string(Name, NameS),
    (   rdf(S, nrp:forSkill, Skill), rdf(S, nrp:parameterName, NameS^^_),
        rdf(S, nrp:forTask, T), subclass_of(TaskType, T)
    ->  true
    ;   rdf(S, nrp:forSkill, Skill), rdf(S, nrp:parameterName, NameS^^_),
        \+ rdf(S, nrp:forTask, _)
    ),
    rdf(S, nrp:parameterValue, V),
    (   V = Value^^_ -> true ; Value = V ).
