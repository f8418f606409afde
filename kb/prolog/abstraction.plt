%   Task abstraction on the NEEMs of two real demonstrations (fixtures made
%   by the project's NEEM builder, see tests/README.md):
%
%     - hang_healingsalve_00: grasp the salve in the basket, take it out,
%       carry it to mounting bar 2 and hang it there, let go. Its task
%       sequences are what `nrp abstract examples/demos/hang_healingsalve_00.json`
%       prints, most specific first.
%     - hang_glitch_healingsalve_00: the salve slips out of the hand in
%       mid-air (Action_3), which no task explains.

:- begin_tests(abstraction,
               [ setup(( nrp_load_ontologies,
                         load_demo_neem(hang_healingsalve_00, _),
                         load_demo_neem(hang_glitch_healingsalve_00, _) )),
                 cleanup(( unload_demo_neem(hang_healingsalve_00),
                           unload_demo_neem(hang_glitch_healingsalve_00) ))
               ]).
:- use_module(nrp, [nrp_load_ontologies/0]).
:- use_module(abstraction, [interpretation/4, interprets_to/2, actions_interpret_to/2,
                            abstraction/2, action_change/2, task_types/1, task_info/2]).
:- use_module(tasks, [task_type/1]).
:- use_module(neem, [neem_episode/2, neem_actions/2, has_time_interval/3]).
:- use_module(query, [kb_iri/2, subclass_of/2, instance_of/2, holds/3]).
:- use_module(graphs, [kb_loaded/2]).
:- use_module(tests/fixtures, [load_demo_neem/2, unload_demo_neem/1, demo_iri/3]).
:- use_module(library(semweb/rdf_db), [rdf/4]).
:- use_module(library(lists), [member/2, nth0/3, nth1/3, append/3, last/2]).
:- use_module(library(apply), [maplist/3]).
:- use_module(library(aggregate), [aggregate_all/3]).
:- use_module(library(solution_sequences), [limit/2]).
:- use_module(library(yall), [(>>)/4]).

hang(Local, IRI) :- demo_iri(hang_healingsalve_00, Local, IRI).
glitch(Local, IRI) :- demo_iri(hang_glitch_healingsalve_00, Local, IRI).

hang_episode(E) :- once(neem_episode(hang_healingsalve_s0100, E)).
glitch_episode(E) :- once(neem_episode(hang_glitch_healingsalve_s1000, E)).

hang_action(I, A) :- hang_episode(E), neem_actions(E, As), nth0(I, As, A).

%   The salve, the hand, the basket and bar 2 of the hang demonstration.
salve(S) :- hang('HealingSalve_0', S).
hand(H) :- hang('Avatar_0_RightHand', H).
basket(B) :- hang('ShoppingBasket_0', B).
bar(B) :- hang('ShelfMountingBar_2', B).

iris(CURIEs, IRIs) :- maplist(kb_iri, CURIEs, IRIs).

task_type_of(Task, Type) :- task_info(Task, task(Type, _, _, _, _, _, _)).

%   The type sequences of the first N candidates of an episode.
candidate_types(E, N, Sequences) :-
    findall(Types,
            ( limit(N, abstraction(E, candidate(Tasks))),
              maplist(task_type_of, Tasks, Types) ),
            Sequences).

superclasses(T, N) :-
    aggregate_all(count, ( subclass_of(T, S), S \== T ), N).

% ------------------------------------------------------------ task types

test(task_types_are_the_defined_ones) :-
    task_types(Types),
    length(Types, 20),
    findall(T, task_type(T), Defined0), sort(Defined0, Defined),
    msort(Types, Defined).

%   Most specific first: more superclasses first, then by IRI.
test(task_types_most_specific_first) :-
    task_types(Types),
    forall(append(_, [A, B|_], Types),
           ( superclasses(A, NA), superclasses(B, NB),
             ( NA > NB ; NA =:= NB, A @< B ) )),
    iris([nrp:'InsertHoleOntoPeg', soma:'Placing', nrp:'ExtractHoleFromPeg', soma:'Transporting'],
         [Insert, Placing, First, Last]),
    once(nth1(I, Types, Insert)), once(nth1(J, Types, Placing)), I < J,
    Types = [First|_],
    last(Types, Last).

% ------------------------------------------------------------ which actions need a task

test(action_change) :-
    hang_episode(E), neem_actions(E, As),
    maplist(action_change, As, Kinds),
    Kinds == [must, must, must, must, must, may, none].

% ------------------------------------------------------------ interpretation/4

%   Action_4 (the salve lands on the bar as the hand lets go): hanging it on
%   the peg, releasing it and placing it, most specific first, each with
%   the salve, the hand and the bar.
test(interpretations_most_specific_first) :-
    hang_action(4, A4),
    salve(S), hand(H), bar(B),
    findall(T-P, interpretation(A4, T, P, _), Found),
    iris([nrp:'InsertHoleOntoPeg', soma:'Releasing', soma:'Placing'], [Insert, Releasing, Placing]),
    Found == [Insert-[S, H, B], Releasing-[S, H, B], Placing-[S, H, B]].

%   Action_2 (the salve leaves the basket): taking it out of the basket is
%   more specific than transporting it, which has no container parameter.
test(interpretations_of_taking_out) :-
    hang_action(2, A2),
    salve(S), hand(H), basket(B),
    findall(T-P, interpretation(A2, T, P, _), Found),
    iris([nrp:'TakingOutOf', soma:'Transporting'], [TakingOut, Transporting]),
    Found == [TakingOut-[S, H, B], Transporting-[S, H]].

%   The proof: which condition held in which situation, from which trace
%   states, in the order of the task's conditions.
test(interpretation_proof) :-
    hang_action(4, A4),
    salve(S), hand(H), bar(B),
    hang('HealingSalve_0_hole', Hole),
    hang(st4_situation, S4), hang(st6_situation, S6),
    kb_iri(nrp:'InsertHoleOntoPeg', Insert),
    once(interpretation(A4, Insert, [S, H, B], Proof)),
    Proof = [ held(initial, grasped(S, H), S4, ["st4"]),
              fact(has_feature(S, Hole)),
              absent(initial, supported(S, Unbound)),
              held(terminal, supported(S, B), S6, ["st6"]),
              fact(is_a(B, nrp:'Peg'))
            ],
    var(Unbound).

test(interpretation_of_a_given_type_only) :-
    hang_action(4, A4),
    kb_iri(soma:'Placing', Placing),
    findall(P, interpretation(A4, Placing, P, _), Ps),
    length(Ps, 1),
    kb_iri(soma:'Grasping', Grasping),
    \+ interpretation(A4, Grasping, _, _).

% ------------------------------------------------------------ interprets_to/2

%   Action_0: the hand closes on the salve. Its one interpretation is a
%   grasping task individual, stored in graph abstraction/<trace id>, with
%   the parameters in the order of nrp:taskParameters and the proof.
test(interprets_to_grasping) :-
    hang_action(0, A0),
    salve(S), hand(H), hang(st4_situation, S4),
    findall(T, interprets_to(A0, T), [Task]),
    iris([soma:'Grasping', nrp:'GraspedObject', nrp:'GripperRole'], [Grasping, Object, Gripper]),
    task_info(Task, Info),
    Info = task(Grasping, A0, 0.0, 2.76667, Params, Proof, [A0]),
    Params == [param(Object, S), param(Gripper, H)],
    Proof = [absent(initial, grasped(S, H)), held(terminal, grasped(S, H), S4, ["st4"])].

test(interprets_to_projects_the_task) :-
    hang_action(0, A0),
    salve(S),
    once(interprets_to(A0, Task)),
    G = 'abstraction/hang_healingsalve_s0100',
    kb_iri(soma:'Grasping', Grasping),
    rdf(Task, rdf:type, Grasping, G),
    rdf(Task, dul:isExecutedIn, A0, G),
    holds(Task, dul:hasParameter, Par),
    holds(Par, nrp:demonstratedBy, S),
    instance_of(Par, shop:'HealingSalve'),               % of the filler's type
    holds(Par, dul:hasRole, Role),
    instance_of(Role, nrp:'GraspedObject'),
    !.

%   Asking again gives the same individual and asserts nothing more.
test(interprets_to_is_idempotent) :-
    hang_action(0, A0),
    once(interprets_to(A0, T1)),
    kb_loaded('abstraction/hang_healingsalve_s0100', N),
    once(interprets_to(A0, T2)),
    T1 == T2,
    kb_loaded('abstraction/hang_healingsalve_s0100', N).

%   Action_5: the hand leaves the salve on the bar: retracting, with the
%   gripper before the object (nrp:taskParameters of soma:Retracting).
test(interprets_to_retracting) :-
    hang_action(5, A5),
    salve(S), hand(H),
    findall(I, ( interprets_to(A5, T), task_info(T, I) ), [Info]),
    iris([soma:'Retracting', nrp:'GripperRole', nrp:'ConnectedObject'], [Retracting, Gripper, Connected]),
    Info = task(Retracting, A5, 8.36667, 8.4, Params, [fact(gripper(H))|_], [A5]),
    Params == [param(Gripper, H), param(Connected, S)].

test(nothing_changes_nothing_interprets) :-
    hang_action(6, A6),
    \+ interprets_to(A6, _).

% ------------------------------------------------------------ actions_interpret_to/2

%   2 readings of Action_2 (taking out of, transporting) x 3 of Action_3
%   (making contact, putting down, transporting) x 3 of Action_4 x (Action_5
%   retracting or nothing): 36 task sequences, no two alike.
test(actions_interpret_to_all_sequences) :-
    hang_episode(E), neem_actions(E, As),
    findall(Ts, actions_interpret_to(As, Ts), All),
    length(All, 36),
    sort(All, Unique), length(Unique, 36),
    All = [First, Second|_],
    maplist(task_type_of, First, Types1),
    iris([soma:'Grasping', soma:'PickingUp', nrp:'TakingOutOf', nrp:'MakingContact',
          nrp:'InsertHoleOntoPeg', soma:'Retracting'], Types1),
    append(Second, [_], First).                 % the same without the may-task

test(actions_interpret_to_executed_in_order) :-
    hang_episode(E), neem_actions(E, As),
    once(actions_interpret_to(As, Tasks)),
    maplist([T, A]>>task_info(T, task(_, A, _, _, _, _, _)), Tasks, Executors),
    append(Executors, [_], As).                 % Action_6 interprets to nothing

test(actions_interpret_to_fails_without_interpretation, [fail]) :-
    glitch_episode(E), neem_actions(E, As),
    actions_interpret_to(As, _).

% ------------------------------------------------------------ abstraction/2

%   The first ten candidates, as nrp abstract prints them: breadth first,
%   by the sum of the positions of the chosen interpretations (every first
%   choice; then one second choice, the last actions' first; ...), so an
%   early action's second reading comes before a late one's third.
test(abstraction_candidates) :-
    hang_episode(E),
    candidate_types(E, 10, Sequences),
    Expected = [ [G, PU, TOO, MC, IHOP, Ret], [G, PU, TOO, MC, IHOP],
                 [G, PU, TOO, MC, Rel, Ret], [G, PU, TOO, PD, IHOP, Ret],
                 [G, PU, Tr, MC, IHOP, Ret], [G, PU, TOO, MC, Rel],
                 [G, PU, TOO, MC, Pl, Ret], [G, PU, TOO, PD, IHOP],
                 [G, PU, TOO, PD, Rel, Ret], [G, PU, TOO, Tr, IHOP, Ret] ],
    iris([soma:'Grasping', soma:'PickingUp', nrp:'TakingOutOf', nrp:'MakingContact',
          nrp:'InsertHoleOntoPeg', soma:'Retracting', soma:'Releasing', soma:'Placing',
          soma:'PuttingDown', soma:'Transporting'],
         [G, PU, TOO, MC, IHOP, Ret, Rel, Pl, PD, Tr]),
    Sequences == Expected,
    aggregate_all(count, abstraction(E, candidate(_)), 36).

%   The first candidate takes every action's most specific interpretation
%   (its first), and leaves out no action it may interpret.
test(abstraction_first_candidate_most_specific) :-
    hang_episode(E), neem_actions(E, As),
    once(abstraction(E, candidate(Tasks))),
    length(Tasks, 6),
    forall(( member(T, Tasks), task_info(T, task(Type, A, _, _, _, _, _)) ),
           ( once(interpretation(A, First, _, _)), First == Type )),
    nth0(6, As, A6),
    \+ ( member(T, Tasks), task_info(T, task(_, A6, _, _, _, _, _)) ).

%   The glitch: one answer, naming Action_3 (3.53333 to 6.1 s), and for
%   each of the 20 task types the condition where it failed, the types that
%   got furthest first: transporting got to its end, where the salve is no
%   longer held.
test(abstraction_explained_failure) :-
    glitch_episode(E),
    findall(R, abstraction(E, R), [no_interpretation(Action, Why)]),
    glitch('Action_3', Action),
    has_time_interval(Action, Begin, End),
    Begin-End == 3.53333-6.1,
    glitch('HealingSalve_0', S), glitch('Avatar_0_RightHand', H),
    iris([soma:'Transporting', soma:'Placing', soma:'Releasing', soma:'PuttingDown', soma:'Holding'],
         Furthest),
    length(Why, 20),
    maplist([failure(T, _, _, _), T]>>true, Why, Types),
    append(Furthest, _, Types),
    task_types(All), msort(All, Sorted), msort(Types, Sorted),
    Furthest = [Transporting|_],
    Why = [failure(Transporting, binding, terminal, grasped(S1, H1))|_],
    S1 == S, H1 == H.

%   Unbound roles in a failed condition stay unbound (null in JSON).
test(abstraction_failure_unbound_roles) :-
    glitch_episode(E),
    once(abstraction(E, no_interpretation(_, Why))),
    kb_iri(soma:'Grasping', Grasping),
    memberchk(failure(Grasping, binding, terminal, grasped(O, G)), Why),
    var(O), var(G), O \== G.

test(abstraction_of_the_glitch_up_to_the_failure) :-
    glitch_episode(E), neem_actions(E, As),
    As = [_, _, _, A3|_],
    action_change(A3, must),
    \+ interprets_to(A3, _).

:- end_tests(abstraction).
