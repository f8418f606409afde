:- module(safe_query,
    [ safe_answers/3,         % +GoalText, +Options, -Dict
      safe_answer_json/3,     % +GoalText, +Options, -Json
      query_libraries/1       % -Libraries
    ]).
/** <module> Safe queries: untrusted goal text, answered under limits

The query service (query_server.pl, started by the HTTP service) answers
goal text written by anyone with this module, but only if the goal is
proven safe, and only within limits:

```
?- safe_answers("subclass_of(shop:'HealingSalve', C)", [max_answers(2)], D).
D = _{answers: [_{'C': "http://...#HealingSalve"}, ...], truncated: true}.
?- safe_answers("shell(ls)", [], D).
D = _{error: _{type: "permission_error", stage: "check", ...}}.
```

A query may read the knowledge base and compute, and nothing else: no
clause, flag, operator, module, file, network or process effect, and no
library loading, so no query can change what another client sees. Three
stages, named in every error as `stage`:

  1. `parse`: the text is read as exactly one term in module `user` (the
     final full stop is optional; text after it is a syntax error).
  2. `check`: SWI-Prolog's library(sandbox) (safe_goal/1) must accept the
     goal: files, shell, network, global variables, threads, halt and
     calls it cannot resolve statically (`call(G)` with G unbound) are
     refused. Our rules are narrower still:
     - the predicates of refused/3 are refused anywhere in the goal term
       (library(sandbox) allows them, but they change clauses, flags,
       operators or tables for everyone, load code, write output that
       goes nowhere, or build text faster than inferences bound it);
     - a goal called (directly or as a meta-argument) may be qualified
       only with a module that exists: calling `m:G` would create m;
     - a list is not a goal (it would consult files);
     - arithmetic is rewritten to be evaluated one operation at a time
       (calls/3), so that the time limit can interrupt it.
     Of the knowledge base only the read-only predicates declared below
     are safe: kb_project/1, kb_unproject/1, kb_load/2, kb_unload/1,
     with_graph/2 and everything that projects are not.
  3. `run`: the goal runs in a Prolog thread of its own, created for it
     and gone after it, with a stack limit, a time limit (wall clock) and
     an inference limit; its input is an empty stream and its output a
     null stream. Thread-local state (flags, global variables, tables)
     dies with the thread. Answers are measured as they are found: when
     their JSON would exceed max_json characters the query stops with
     `answer_too_large` (big integers count their digits, shared
     subterms count each time they would be written), and a cyclic
     answer is an error. Exceeding a limit gives `time_limit_exceeded`,
     `inference_limit_exceeded` or `resource_error` (stack).

Big integers live on the thread's stacks, so the stack limit bounds
them too: with the default 32 MB no single arithmetic operation takes
more than about half a second here, and as every operation of a query's
arithmetic is a step of its own, that is how far a query can overrun
its time limit (GMP cannot be interrupted within an operation; SWI-Prolog
evaluates a whole expression without checking for signals, which is why
expressions are split).

Options (defaults in brackets): max_answers(N) [100], time_limit(Sec)
[5], inference_limit(N) [10 000 000], stack_limit(Bytes) [32 MB],
max_json(Chars) [1 000 000].

The JSON shapes are those of bridge.pl (`answers` and `truncated`, or
`error` with `type`, `message`, `term`) plus `stage` in errors. An error
term too large to show (its culprit a huge answer) is abbreviated.

Not bounded here: memory a goal takes through atoms it creates lives
outside the Prolog stacks until atom garbage collection; the query
service runs in a process of its own under an OS memory limit.
*/

:- use_module(library(sandbox), [safe_goal/1]).
:- use_module(library(http/json), [json_write_dict/3]).
:- use_module(library(time), [call_with_time_limit/2]).
:- use_module(library(option), [option/3]).
:- use_module(library(error), [must_be/2, instantiation_error/1, syntax_error/1]).
:- use_module(library(apply), [maplist/3, maplist/4, include/3, foldl/4]).
:- use_module(library(lists), [member/2, append/2, append/3]).
:- use_module(library(yall), [(>>)/3, (>>)/4, (>>)/5]).
:- use_module(library(occurs), [sub_term/2]).
:- use_module(library(solution_sequences), [limit/2]).
:- use_module(bridge, [term_json/2, error_dict/2]).
:- use_module(nrp, []).                 % the knowledge base whose read-only part is declared below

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
%   the sandbox checks those goals in turn (those of `M:[G, ...]` as M:G).
sandbox:safe_meta(query:kb_call(Goal), Called) :-
    kb_call_goals(Goal, Called).

kb_call_goals(Goal, _) :-
    var(Goal), !,
    instantiation_error(Goal).
kb_call_goals(M:Goals, Called) :-
    is_list(Goals), !,
    maplist(qualified(M), Goals, Called).
kb_call_goals(Goals, Goals) :-
    is_list(Goals), !.
kb_call_goals(Goal, [Goal]).

qualified(M, G, M:G).

%!  query_libraries(-Libraries) is det.
%
%   The libraries whose predicates a query may use besides the built-ins
%   and the knowledge base. The query service imports them into `user`
%   when it starts and then turns autoloading off, so a query can never
%   load a library (library(sandbox) would allow it, and the library
%   would then be loaded for every client).

query_libraries([ library(lists), library(apply), library(aggregate), library(pairs),
                  library(yall), library(solution_sequences), library(ordsets),
                  library(error), library(dicts), library(strings), library(occurs)
                ]).

%!  refused(?Name, ?Arity, ?Why) is nondet.
%
%   Predicates refused anywhere in a goal term, although library(sandbox)
%   would allow them, and why.

refused(Name, Arity, "it changes clauses: the knowledge base is read-only here") :-
    member(Name/Arity, [assert/1, asserta/1, asserta/2, assertz/1, assertz/2, retract/1,
                        retractall/1, abolish/1, abolish/2, erase/1, recorda/2, recorda/3,
                        recordz/2, recordz/3]).
refused(Name, Arity, "it changes the Prolog system for every client") :-
    member(Name/Arity, [set_prolog_flag/2, create_prolog_flag/3, op/3, set_prolog_stack/2,
                        style_check/1, set_stream/2, abolish_all_tables/0,
                        abolish_table_subgoals/1, abolish_module_tables/1, (table)/1,
                        (dynamic)/1, (dynamic)/2, (discontiguous)/1, (multifile)/1,
                        (initialization)/1, (initialization)/2, expects_dialect/1,
                        set_random/1, garbage_collect_atoms/0, prolog_load_context/2]).
refused(Name, Arity, "it loads code, which a query may not") :-
    member(Name/Arity, [use_module/1, use_module/2, load_files/1, load_files/2,
                        ensure_loaded/1, consult/1, reexport/1, reexport/2, autoload/1,
                        autoload/2, include/1, use_foreign_library/1, use_foreign_library/2,
                        load_foreign_library/1, load_foreign_library/2, make/0,
                        autoload_all/0, autoload_path/1, require/1]).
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
%   for GoalText, parsed, checked and run, as the module doc describes, in
%   a thread created for this query alone. Never fails or raises.

safe_answers(GoalText, Options, Dict) :-
    option(stack_limit(Stack), Options, 33_554_432),
    setup_call_cleanup(
        message_queue_create(Queue),
        ( thread_create(reply(Queue, GoalText, Options), Id, [stack_limit(Stack)]),
          thread_join(Id, Status),
          (   thread_get_message(Queue, reply(Dict0), [timeout(0)])
          ->  Dict = Dict0
          ;   Status = exception(E)
          ->  stage_error(run, E, Dict)
          ;   stage_error(run, error(system_error(Status), _), Dict)
          )
        ),
        message_queue_destroy(Queue)).

reply(Queue, GoalText, Options) :-
    catch(staged_answers(GoalText, Options, Dict), E, stage_error(run, E, Dict)),
    thread_send_message(Queue, reply(Dict)).

staged_answers(GoalText, Options, Dict) :-
    catch(parse_goal(GoalText, Goal, Bindings), E, true),
    (   nonvar(E)
    ->  stage_error(parse, E, Dict)
    ;   catch(check_goal(Goal, Checked), E2, true),
        (   nonvar(E2)
        ->  stage_error(check, E2, Dict)
        ;   catch(collect(Checked, Bindings, Options, Dict), E3, stage_error(run, E3, Dict))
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

%   check_goal(+Goal, -Checked): no refused/3 predicate anywhere in Goal;
%   Checked is Goal with its arithmetic made interruptible (calls/3), and
%   safe_goal/1 accepts it.
check_goal(Goal, Checked) :-
    (   sub_term(Sub, Goal), callable(Sub),
        functor(Sub, Name, Arity), refused(Name, Arity, Why)
    ->  format(string(Msg), "~w/~w is not allowed in a query: ~w", [Name, Arity, Why]),
        throw(error(permission_error(call, sandboxed, Name/Arity), context(_, Msg)))
    ;   true
    ),
    calls(user, Goal, Checked),
    safe_goal(user:Checked).

		 /*******************************
		 *      THE GOALS CALLED        *
		 *******************************/

%   calls(+Module, +Goal0, -Goal): Goal is Goal0 with every goal it calls,
%   directly or as a meta-argument (by the meta_predicate declarations,
%   lambdas included), checked and rewritten:
%
%     - a qualified goal must name an existing module (calling `m:G`
%       would create module m), and a list is not a goal (it consults);
%     - arithmetic is evaluated one operation at a time (safe_is/2 and
%       the comparisons below), so the time limit can interrupt it
%       between operations: SWI-Prolog evaluates a whole expression,
%       such as a product of a thousand big integers, without checking
%       for signals. Library predicates that evaluate expressions they
%       are given (sum_list/2, aggregate_all/3 with sum or max, limit/2,
%       ...) get their expressions evaluated the same way first.
%
%   Unbound goals are left as they are: safe_goal/1 refuses them.

calls(_, Goal, Goal) :-
    var(Goal), !.
calls(_, M:Goal0, M:Goal) :- !,
    (   var(M)
    ->  Goal = Goal0
    ;   atom(M), current_module(M)
    ->  calls(M, Goal0, Goal)
    ;   format(string(Msg), "~q is not a module: a query may call only existing modules", [M]),
        throw(error(permission_error(call, module, M), context(_, Msg)))
    ).
calls(_, Goal, _) :-
    Goal = [_|_], !,
    throw(error(permission_error(call, sandboxed, consult/1),
                context(_, "a list is not a goal in a query: it would load files"))).
calls(_, Goal0, safe_query:Goal) :-
    compound(Goal0), compound_name_arguments(Goal0, Name, [A, B]),
    arithmetic(Name, Safe), !,
    Goal =.. [Safe, A, B].
calls(M, Goal0, (Evaluate, Goal)) :-
    evaluating(Goal0, Evaluate, Goal1), !,
    meta_arguments(M, Goal1, Goal).
calls(M, Goal0, Goal) :-
    meta_arguments(M, Goal0, Goal).

%   meta_arguments(+M, +Goal0, -Goal): Goal0 with its meta-arguments
%   rewritten by calls/3.
meta_arguments(M, Goal0, Goal) :-
    callable(Goal0),
    predicate_property(M:Goal0, meta_predicate(Spec)), !,
    Goal0 =.. [Name|Args0],
    Spec =.. [_|Specs],
    maplist(meta_argument(M), Specs, Args0, Args),
    Goal =.. [Name|Args].
meta_arguments(_, Goal, Goal).

meta_argument(M, 0, Goal0, Goal) :- !,
    calls(M, Goal0, Goal).
meta_argument(M, ^, Goal0, Goal) :- !,
    existential(Goal0, Vars, Inner0, Goal, Inner),
    calls(M, Inner0, Inner),
    ignore(Vars = []).
meta_argument(M, N, Closure0, Closure) :-
    integer(N), N > 0, !,
    closure(M, N, Closure0, Closure).
meta_argument(M, :, Arg0, Arg) :- !,              % kb_call/1: a goal or a list of goals
    (   nonvar(Arg0), Arg0 = Q:Goals0, is_list(Goals0)
    ->  calls(M, Q:true, _), maplist(calls(Q), Goals0, Goals), Arg = Q:Goals
    ;   is_list(Arg0)
    ->  maplist(calls(M), Arg0, Arg)
    ;   calls(M, Arg0, Arg)
    ).
meta_argument(_, _, Arg, Arg).

%   existential(+Goal0, -Vars, -Inner0, -Goal, ?Inner): Goal0 is
%   V1^...^Inner0; Goal is the same prefix over Inner.
existential(G, [], G, I, I) :- var(G), !.
existential(V^G0, [V|Vs], I0, V^G, I) :- !, existential(G0, Vs, I0, G, I).
existential(G, [], G, I, I).

%   closure(+M, +Extra, +Closure0, -Closure): a closure called with Extra
%   more arguments: lambdas get their bodies rewritten, arithmetic
%   closures (`is`, `<`, ...) their safe versions.
closure(_, _, C, C) :- var(C), !.
closure(_, N, Q:C0, Q:C) :- !,
    calls(user, Q:true, _),
    closure(Q, N, C0, C).
closure(M, _, Free/Lambda0, Free/Lambda) :- !,
    closure(M, 0, Lambda0, Lambda).
closure(M, _, Params>>Body0, Params>>Body) :- !,
    calls(M, Body0, Body).
closure(M, _, \X^Body0, \X^Body) :- !,
    closure(M, 0, Body0, Body).
closure(_, N, Name, safe_query:Safe) :-
    atom(Name), N =:= 2, arithmetic(Name, Safe), !.
closure(_, N, C0, safe_query:C) :-
    compound(C0), compound_name_arguments(C0, Name, Args), length(Args, K), K + N =:= 2,
    arithmetic(Name, Safe), !,
    compound_name_arguments(C, Safe, Args).
closure(M, 0, C0, C) :- !,
    calls(M, C0, C).
closure(_, _, C, C).

arithmetic(is, safe_is).
arithmetic(<, safe_lt).
arithmetic(>, safe_gt).
arithmetic(=<, safe_le).
arithmetic(>=, safe_ge).
arithmetic(=:=, safe_eq).
arithmetic(=\=, safe_ne).

%   evaluating(+Goal0, -Evaluate, -Goal): Goal0 calls a library predicate
%   that evaluates expressions it is given; Evaluate evaluates them and
%   Goal is that call on the values.
evaluating(sum_list(L, S), safe_query:safe_numbers(L, Ns), sum_list(Ns, S)).
evaluating(sumlist(L, S), safe_query:safe_numbers(L, Ns), sum_list(Ns, S)).
evaluating(max_list(L, S), safe_query:safe_numbers(L, Ns), max_list(Ns, S)).
evaluating(min_list(L, S), safe_query:safe_numbers(L, Ns), min_list(Ns, S)).
evaluating(limit(C, G), safe_query:safe_is(N, C), limit(N, G)).
evaluating(offset(C, G), safe_query:safe_is(N, C), offset(N, G)).
evaluating(call_nth(G, C), (var(C) -> N = C ; safe_query:safe_is(N, C)), call_nth(G, N)).
evaluating(aggregate_all(Spec0, G, R), true, aggregate_all(Spec, (G, Evals), R)) :-
    aggregate_template(Spec0, Spec, Evals).
evaluating(aggregate(Spec0, G0, R), true, aggregate(Spec, G, R)) :-
    bagof_template(Spec0, G0, Spec, G).
evaluating(aggregate(Spec0, D, G0, R), true, aggregate(Spec, D, G, R)) :-
    bagof_template(Spec0, G0, Spec, G).

%   bagof_template(+Spec0, +Goal0, -Spec, -Goal): as aggregate_template/3
%   for the bagof/3-based aggregate/3,4: the variables of the original
%   template stay out of the grouping (they become existential).
bagof_template(Spec0, G0, Spec, G) :-
    aggregate_template(Spec0, Spec, Evals),
    existential(G0, _, Inner, G1, (Inner, Evals)),
    term_variables(Spec0, Vars),
    foldl([V, Gi, V^Gi]>>true, Vars, G1, G).

%   aggregate_template(+Spec0, -Spec, -Evals): Spec is Spec0 with each
%   expression it aggregates numerically replaced by a variable that
%   Evals binds (true when there is none).
aggregate_template(Spec0, Spec, Evals) :-
    template(Spec0, Spec, List),
    foldl([E, G0, (G0, E)]>>true, List, true, Evals).

template(S, S, []) :- var(S), !.
template(S, S, []) :- atomic(S), !.
template(sum(E), sum(V), [safe_query:safe_is(V, E)]) :- !.
template(max(E), max(V), [safe_query:safe_is(V, E)]) :- !.
template(min(E), min(V), [safe_query:safe_is(V, E)]) :- !.
template(max(E, W), max(V, W), [safe_query:safe_is(V, E)]) :- !.
template(min(E, W), min(V, W), [safe_query:safe_is(V, E)]) :- !.
template(S, S, []) :- functor(S, Name, 1), memberchk(Name, [bag, set, count]), !.
template(S0, S, Evals) :-
    compound_name_arguments(S0, Name, Args0),
    maplist(template, Args0, Args, Lists),
    append(Lists, Evals),
    compound_name_arguments(S, Name, Args).

		 /*******************************
		 *     INTERRUPTIBLE ARITHMETIC *
		 *******************************/

%   safe_is(?Value, +Expr) is semidet: Value is Expr, evaluated one
%   operation at a time (the same answers and errors as is/2).
safe_is(Value, Expr) :-
    evaluate(Expr, V),
    Value = V.

safe_lt(A, B) :- evaluate(A, X), evaluate(B, Y), X < Y.
safe_gt(A, B) :- evaluate(A, X), evaluate(B, Y), X > Y.
safe_le(A, B) :- evaluate(A, X), evaluate(B, Y), X =< Y.
safe_ge(A, B) :- evaluate(A, X), evaluate(B, Y), X >= Y.
safe_eq(A, B) :- evaluate(A, X), evaluate(B, Y), X =:= Y.
safe_ne(A, B) :- evaluate(A, X), evaluate(B, Y), X =\= Y.

%   safe_numbers(+List, -Numbers): each expression of List evaluated.
safe_numbers(List, Numbers) :-
    must_be(list, List),
    maplist(evaluate, List, Numbers).

evaluate(E, _) :-
    var(E), !,
    instantiation_error(E).
evaluate(E, E) :-
    number(E), !.
evaluate(E, V) :-
    ( atomic(E) ; E = [_] ), !,              % pi, random, cputime, "a", [X]
    V is E.
evaluate(E, V) :-
    compound_name_arguments(E, Name, Args),
    maplist(evaluate, Args, Values),
    compound_name_arguments(Step, Name, Values),
    V is Step.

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
text_size(T, L0, L) :- integer(T), !, integer_digits(T, N), L is L0 - N - 2, L >= 0.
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

%   integer_digits(+I, -N): an upper bound of the decimal digits of I
%   (with its sign), without writing it: log10(2) < 0.30103.
integer_digits(0, 1) :- !.
integer_digits(I, N) :-
    N is truncate((msb(abs(I)) + 1) * 0.30103) + 2.

%   Declared safe (after their definitions, which library(sandbox)
%   checks for): they call only is/2, the comparisons, must_be/2 and
%   maplist/3.
sandbox:safe_primitive(safe_query:safe_is(_, _)).
sandbox:safe_primitive(safe_query:safe_lt(_, _)).
sandbox:safe_primitive(safe_query:safe_gt(_, _)).
sandbox:safe_primitive(safe_query:safe_le(_, _)).
sandbox:safe_primitive(safe_query:safe_ge(_, _)).
sandbox:safe_primitive(safe_query:safe_eq(_, _)).
sandbox:safe_primitive(safe_query:safe_ne(_, _)).
sandbox:safe_primitive(safe_query:safe_numbers(_, _)).

		 /*******************************
		 *            ERRORS            *
		 *******************************/

%   stage_error(+Stage, +Error, -Dict): bridge.pl's error object plus the
%   stage; our own limits get a message that names the limit.
stage_error(Stage, inference_limit_exceeded(N), Dict) :- !,
    format(string(Msg), "the goal needed more than ~D inferences (the inference limit)", [N]),
    own_error(Stage, "inference_limit_exceeded", Msg, Dict).
stage_error(Stage, time_limit_exceeded, Dict) :- !,
    own_error(Stage, "time_limit_exceeded", "the goal ran out of time (the time limit, wall clock)", Dict).
stage_error(Stage, answer_too_large(N), Dict) :- !,
    format(string(Msg), "the answers are larger than ~D characters of JSON: ask for fewer \c
                         answers or smaller terms", [N]),
    own_error(Stage, "answer_too_large", Msg, Dict).
stage_error(Stage, error(Formal, context(_, Msg)), Dict) :-
    string(Msg), !,
    error_type_name(Formal, Type),
    shown(error(Formal, _), Shown),
    with_output_to(string(Term), print(Shown)),
    Dict = _{error: _{type: Type, stage: Stage, message: Msg, term: Term}}.
stage_error(Stage, Error, _{error: Err}) :-
    shown(Error, Shown),
    error_dict(Shown, _{error: Err0}),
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
