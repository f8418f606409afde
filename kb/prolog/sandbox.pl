:- module(safe_query,
    [ safe_answer_json/3,     % +GoalText, +Options, -Json
      safe_answers/3          % +GoalText, +Options, -Dict
    ]).
/** <module> Safe queries: untrusted goal text, answered under limits

The HTTP query endpoint (`api/server.py`) sends goal text written by
anyone; this module answers it like bridge:answer_json/4 does, but only
if the goal is proven safe, and only within limits:

```
?- safe_answer_json("subclass_of(shop:'HealingSalve', C)", [max_answers(2)], J).
J = "{\"answers\": [{\"C\": \"http://...#HealingSalve\"}, ...], \"truncated\": true}".
?- safe_answer_json("shell(ls)", [], J).
J = "{\"error\": {\"type\": \"permission_error\", \"stage\": \"check\", ...}}".
```

Three stages, named in every error as `stage`:

  1. `parse`: the text is read as exactly one term in module `user` (the
     final full stop is optional; text after it is a syntax error).
  2. `check`: SWI-Prolog's library(sandbox) (safe_goal/1) must accept the
     goal: files, shell, network, flags, global variables, threads,
     halt and calls it cannot resolve statically (`call(G)` with G
     unbound) are refused. On top of that we refuse, anywhere in the
     goal term, the predicates of refused/3: clause changes (the sandbox
     would allow assert/retract of facts in `user`; our KB is read-only
     here), output (it goes nowhere anyway) and text builders whose
     result can grow faster than the inferences spent (atom_concat/3
     doubles a text per inference, format/3 with `~*c` makes a text of
     any length in one). Of the knowledge base only the read-only
     predicates declared below are safe: kb_project/1, kb_unproject/1,
     kb_load/2, kb_unload/1, with_graph/2 and everything that projects
     (interprets_to/2, abstraction/2) are not.
  3. `run`: the goal runs in a Prolog thread of its own with a stack
     limit, a time limit (wall clock) and an inference limit; its input is an
     empty stream and its output a null stream. Answers are measured as
     they are found: when their JSON would exceed max_json characters
     the query stops with `answer_too_large` (shared subterms count each
     time they would be written), and a cyclic answer is an error.
     Exceeding a limit gives `time_limit_exceeded`,
     `inference_limit_exceeded` or `resource_error` (stack).

Options (defaults in brackets): max_answers(N) [100], time_limit(Sec)
[5], inference_limit(N) [10 000 000], stack_limit(Bytes) [256 MB],
max_json(Chars) [1 000 000].

The JSON shapes are those of bridge.pl (`answers` and `truncated`, or
`error` with `type`, `message`, `term`) plus `stage` in errors. An error
term too large to show (its culprit a huge answer) is abbreviated.

Not bounded: memory a goal takes through atoms it creates (atom_codes/2
of a long list, many times) lives outside the Prolog stacks until atom
garbage collection; run a server open to untrusted clients under an OS
memory limit as well.
*/

:- use_module(library(sandbox)).
:- use_module(library(http/json)).
:- use_module(library(time)).
:- use_module(library(option)).
:- use_module(library(error)).
:- use_module(library(apply)).
:- use_module(library(lists)).
:- use_module(library(yall)).
:- use_module(bridge, [term_json/2]).

		 /*******************************
		 *      SAFE KB PREDICATES      *
		 *******************************/

%   The read-only part of the knowledge base. library(sandbox) cannot
%   verify these itself (they call rdf_db internals it does not know), so
%   they are declared safe primitives: each reads the triple store or the
%   TF tracks and asserts nothing.

:- multifile sandbox:safe_primitive/1, sandbox:safe_meta/2.

sandbox:safe_primitive(query:holds(_, _, _)).
sandbox:safe_primitive(query:instance_of(_, _)).
sandbox:safe_primitive(query:subclass_of(_, _)).
sandbox:safe_primitive(query:is_class(_)).
sandbox:safe_primitive(query:is_individual(_)).
sandbox:safe_primitive(query:kb_iri(_, _)).
sandbox:safe_primitive(graphs:kb_loaded(_, _)).
sandbox:safe_primitive(tf:tf_pose(_, _, _)).
sandbox:safe_primitive(tf:tf_track(_, _)).
sandbox:safe_primitive(neem:neem_episode(_, _)).
sandbox:safe_primitive(neem:neem_actions(_, _)).
sandbox:safe_primitive(neem:has_time_interval(_, _, _)).
sandbox:safe_primitive(neem:has_initial_situation(_, _)).
sandbox:safe_primitive(neem:has_runtime_situation(_, _)).
sandbox:safe_primitive(neem:has_terminal_situation(_, _)).
sandbox:safe_primitive(neem:situation_state(_, _)).
sandbox:safe_primitive(neem:binary_related(_, _, _, _, _, _)).
sandbox:safe_primitive(neem:object_grasped(_, _, _)).
sandbox:safe_primitive(neem:object_supported(_, _, _)).
sandbox:safe_primitive(neem:objects_touch(_, _, _)).
sandbox:safe_primitive(neem:object_contained(_, _, _)).
sandbox:safe_primitive(conditions:relation_holds(_, _)).
sandbox:safe_primitive(conditions:scope_situation(_, _, _)).
sandbox:safe_primitive(conditions:situation_trace_states(_, _)).
sandbox:safe_primitive(tasks:satisfies_pre(_, _)).
sandbox:safe_primitive(tasks:satisfies_run(_, _)).
sandbox:safe_primitive(tasks:satisfies_post(_, _)).
sandbox:safe_primitive(tasks:task_type(_)).
sandbox:safe_primitive(abstraction:interpretation(_, _, _, _)).
sandbox:safe_primitive(abstraction:task_types(_)).
sandbox:safe_primitive(abstraction:task_info(_, _)).
sandbox:safe_primitive(abstraction:action_change(_, _)).
sandbox:safe_primitive(grounding:relaxation_levels(_, _)).
sandbox:safe_primitive(grounding:designate(_, _, _, _, _)).
sandbox:safe_primitive(grounding:assign_objects(_, _, _)).
sandbox:safe_primitive(grounding:skill_parameter(_, _, _, _)).
sandbox:safe_primitive(rdf11:rdf(_, _, _)).
sandbox:safe_primitive(rdf11:rdf(_, _, _, _)).
sandbox:safe_primitive(rdf11:rdf_has(_, _, _)).
sandbox:safe_primitive(rdf11:rdf_reachable(_, _, _)).

%   kb_call/1 calls its goal, or each goal of a list, and nothing else:
%   the sandbox checks those goals in turn.
sandbox:safe_meta(query:kb_call(Goal), Called) :-
    kb_call_goals(Goal, Called).

kb_call_goals(Goal, _) :-
    var(Goal), !,
    instantiation_error(Goal).
kb_call_goals(M:Goals, Called) :-
    is_list(Goals), !,
    maplist([G, M:G]>>true, Goals, Called).
kb_call_goals(Goals, Goals) :-
    is_list(Goals), !.
kb_call_goals(Goal, [Goal]).

%!  refused(?Name, ?Arity, ?Why) is nondet.
%
%   Predicates refused anywhere in a goal term, although library(sandbox)
%   would allow them, and why.

refused(Name, Arity, "it changes clauses: the knowledge base is read-only here") :-
    member(Name/Arity, [assert/1, asserta/1, asserta/2, assertz/1, assertz/2, retract/1,
                        retractall/1, abolish/1, abolish/2, erase/1, recorda/2, recorda/3,
                        recordz/2, recordz/3]).
refused(Name, Arity, "it writes output, which a query cannot return") :-
    member(Name/Arity, [write/1, write/2, print/1, print/2, writeq/1, writeq/2, write_canonical/1,
                        write_canonical/2, write_term/2, write_term/3, writeln/1, writeln/2,
                        portray_clause/1, portray_clause/2, portray_clause/3, print_message/2,
                        format/1, format/2, tab/1, tab/2, with_output_to/2, assertion/1,
                        debug/3]).
refused(Name, Arity, "its text can grow faster than the inference limit bounds it") :-
    member(Name/Arity, [format/3, format_atom/3, sformat/2, sformat/3, term_to_atom/2,
                        term_string/2, term_string/3, atom_concat/3, string_concat/3,
                        atomic_list_concat/2, atomic_list_concat/3, text_concat/3,
                        atomics_to_string/2, sub_atom/5, with_output_to/3]).

		 /*******************************
		 *           ANSWERS            *
		 *******************************/

%!  safe_answer_json(+GoalText, +Options, -Json) is det.
%
%   Json is the JSON text of safe_answers/3. Never fails or raises.

safe_answer_json(GoalText, Options, Json) :-
    safe_answers(GoalText, Options, Dict),
    with_output_to(string(Json), json_write_dict(current_output, Dict, [width(0)])).

%!  safe_answers(+GoalText, +Options, -Dict) is det.
%
%   Dict is `_{answers: Answers, truncated: Bool}` or `_{error: Error}`
%   for GoalText, parsed, checked and run as the module doc describes.

safe_answers(GoalText, Options, Dict) :-
    catch(parse_goal(GoalText, Goal, Bindings), E, true),
    (   nonvar(E)
    ->  error_dict(parse, E, Dict)
    ;   catch(check_goal(Goal), E2, true),
        (   nonvar(E2)
        ->  error_dict(check, E2, Dict)
        ;   run_isolated(Goal, Bindings, Options, Dict)
        )
    ).

%   parse_goal(+Text, -Goal, -Bindings): exactly one term, the final full
%   stop optional; text after it is an error, not silently ignored.
parse_goal(Text, Goal, Bindings) :-
    must_be(text, Text),
    split_string(Text, "", " \t\r\n", [Trimmed]),
    (   Trimmed == ""
    ->  syntax_error('empty goal')
    ;   sub_string(Trimmed, _, 1, 0, ".")
    ->  Full = Trimmed
    ;   string_concat(Trimmed, " .", Full)
    ),
    term_string(Goal, Full, [variable_names(Bindings), module(user)]),
    setup_call_cleanup(                 % term_string/3 ignores what follows the term
        open_string(Full, In),
        ( read_term(In, _, []),
          catch(read_term(In, Rest, []), _, Rest = more)
        ),
        close(In)),
    (   Rest == end_of_file
    ->  true
    ;   syntax_error('text after the full stop: send one goal')
    ).

%   check_goal(+Goal): no refused/3 predicate anywhere, then safe_goal/1.
check_goal(Goal) :-
    (   sub_term(Sub, Goal), callable(Sub),
        functor(Sub, Name, Arity), refused(Name, Arity, Why)
    ->  format(string(Msg), "~w/~w is not allowed in a query: ~w", [Name, Arity, Why]),
        throw(error(permission_error(call, sandboxed, Name/Arity), context(_, Msg)))
    ;   true
    ),
    safe_goal(user:Goal).

%   run_isolated(+Goal, +Bindings, +Options, -Dict): run in a fresh
%   thread with the stack limit; the reply comes back through a queue.
run_isolated(Goal, Bindings, Options, Dict) :-
    option(stack_limit(Stack), Options, 268_435_456),
    setup_call_cleanup(
        message_queue_create(Queue),
        ( thread_create(reply(Queue, Goal, Bindings, Options), Id, [stack_limit(Stack)]),
          thread_join(Id, Status),
          (   thread_get_message(Queue, reply(Dict0), [timeout(0)])
          ->  Dict = Dict0
          ;   Status = exception(E)
          ->  error_dict(run, E, Dict)
          ;   error_dict(run, error(system_error(Status), _), Dict)
          )
        ),
        message_queue_destroy(Queue)).

reply(Queue, Goal, Bindings, Options) :-
    catch(collect(Goal, Bindings, Options, Dict), E, error_dict(run, E, Dict)),
    thread_send_message(Queue, reply(Dict)).

collect(Goal, Bindings, Options, _{answers: Answers, truncated: Truncated}) :-
    option(max_answers(Max), Options, 100),
    option(time_limit(Time), Options, 5),
    option(inference_limit(Inferences), Options, 10_000_000),
    option(max_json(MaxJson), Options, 1_000_000),
    Limit is Max + 1,
    Budget = budget(MaxJson),
    open_string("", In),
    open_null_stream(Out),
    set_input(In),
    set_output(Out),
    call_with_time_limit(Time,
        call_with_inference_limit(
            findall(Answer,
                    limit(Limit, ( user:Goal, answer_json(Bindings, Budget, MaxJson, Answer) )),
                    All),
            Inferences, Result)),
    (   Result == inference_limit_exceeded
    ->  throw(inference_limit_exceeded(Inferences))
    ;   true
    ),
    (   length(All, N), N > Max
    ->  length(Answers, Max), append(Answers, _, All), Truncated = true
    ;   Answers = All, Truncated = false
    ).

%   answer_json(+Bindings, !Budget, +MaxJson, -Dict): the named bindings as
%   JSON values, after charging their size to the shared budget.
answer_json(Bindings, Budget, MaxJson, Dict) :-
    include([Name=_]>>(\+ sub_atom(Name, 0, _, _, '_')), Bindings, Named),
    arg(1, Budget, Left0),
    (   cyclic_term(Named)
    ->  throw(error(type_error(acyclic_term, answer), context(_, "an answer is a cyclic term")))
    ;   text_size(Named, Left0, Left)
    ->  nb_setarg(1, Budget, Left)
    ;   throw(answer_too_large(MaxJson))
    ),
    maplist([Name=Value, Name-Json]>>term_json(Value, Json), Named, Pairs),
    dict_pairs(Dict, _, Pairs).

%   text_size(+Term, +Left0, -Left): Term written takes Left0 - Left
%   characters (roughly: as JSON, with the punctuation); fails as soon as
%   more than Left0 would be needed, so the walk is bounded by Left0.
text_size(T, L0, L) :- var(T), !, L is L0 - 4, L >= 0.
text_size(T, L0, L) :- atom(T), !, atom_length(T, N), L is L0 - N - 3, L >= 0.
text_size(T, L0, L) :- string(T), !, string_length(T, N), L is L0 - N - 3, L >= 0.
text_size(T, L0, L) :- number(T), !, L is L0 - 24, L >= 0.
text_size(T, L0, L) :- atomic(T), !, L is L0 - 40, L >= 0.      % [], blobs
text_size(T, L0, L) :-
    compound_name_arity(T, Name, Arity),
    (   atom(Name) -> atom_length(Name, N) ; N = 8 ),           % dicts: C'dict'
    L1 is L0 - N - 24, L1 >= 0,
    text_size_args(1, Arity, T, L1, L).

text_size_args(I, Arity, _, L, L) :- I > Arity, !.
text_size_args(I, Arity, T, L0, L) :-
    arg(I, T, A),
    text_size(A, L0, L1),
    I1 is I + 1,
    text_size_args(I1, Arity, T, L1, L).

		 /*******************************
		 *            ERRORS            *
		 *******************************/

%   error_dict(+Stage, +Error, -Dict): bridge.pl's error object plus the
%   stage; our own limits get a message that names the limit.
error_dict(Stage, inference_limit_exceeded(N), Dict) :- !,
    format(string(Msg), "the goal needed more than ~D inferences (the inference limit)", [N]),
    own_error(Stage, "inference_limit_exceeded", Msg, Dict).
error_dict(Stage, time_limit_exceeded, Dict) :- !,
    own_error(Stage, "time_limit_exceeded", "the goal ran out of time (the time limit, wall clock)", Dict).
error_dict(Stage, answer_too_large(N), Dict) :- !,
    format(string(Msg), "the answers are larger than ~D characters of JSON: ask for fewer \c
                         answers or smaller terms", [N]),
    own_error(Stage, "answer_too_large", Msg, Dict).
error_dict(Stage, error(Formal, context(_, Msg)), Dict) :-
    string(Msg), !,
    error_type_name(Formal, Type),
    shown(error(Formal, _), Shown),
    with_output_to(string(Term), print(Shown)),
    Dict = _{error: _{type: Type, stage: Stage, message: Msg, term: Term}}.
error_dict(Stage, Error, _{error: Err}) :-
    shown(Error, Shown),
    bridge:error_dict(Shown, _{error: Err0}),
    Err = Err0.put(stage, Stage).

own_error(Stage, Type, Msg, _{error: _{type: Type, stage: Stage, message: Msg, term: ""}}).

error_type_name(Formal, Type) :-
    (   compound(Formal) -> compound_name_arity(Formal, Name, _) ; Name = Formal ),
    atom_string(Name, Type).

%   shown(+Error, -Shown): Error, or with its arguments abbreviated when
%   printing it would take more than 2000 characters.
shown(Error, Error) :-
    \+ cyclic_term(Error),
    text_size(Error, 2000, _), !.
shown(error(Formal, _), error(Short, _)) :-
    compound(Formal), !,
    compound_name_arguments(Formal, Name, Args0),
    maplist(short_arg, Args0, Args),
    compound_name_arguments(Short, Name, Args).
shown(error(Formal, _), error(Formal, _)) :- atomic(Formal), !.
shown(_, error(too_large_to_show, _)).

short_arg(A, A) :- atomic(A), text_size(A, 200, _), !.
short_arg(_, '...').
