:- begin_tests(sandbox, [setup(nrp_load_ontologies)]).
:- use_module(nrp).
:- use_module(sandbox).
:- use_module(library(http/json)).

answers(Text, Answers) :-
    safe_answers(Text, [max_answers(5), time_limit(2)], Dict),
    Answers = Dict.answers.

refused(Text, Stage, Type) :-
    safe_answers(Text, [time_limit(2), inference_limit(1_000_000)], Dict),
    Err = Dict.error,
    text_to_string(Err.stage, Stage),
    text_to_string(Err.type, Type).

test(kb_read_predicates_answer, [true(Cs == ["http://w3id.org/nrp/shop#HealingSalve"])]) :-
    answers("subclass_of(shop:'HealingSalve', C), C == shop:'HealingSalve'", _),
    answers("subclass_of(shop:'HealingSalve', C), !", Answers),
    findall(C, member(_{'C': C}, Answers), Cs).

test(kb_call_list_is_checked_goal_by_goal) :-
    answers("kb_call([subclass_of(shop:'HealingSalve', C), true])", [_|_]),
    refused("kb_call([true, shell(ls)])", "check", "permission_error").

test(shell_open_consult_halt_refused) :-
    forall(member(G, ["shell(ls)", "open('/etc/passwd', read, _)", "consult('/tmp/x')", "halt",
                      "tcp_socket(_)", "system:shell(ls)"]),
           refused(G, "check", "permission_error")).

test(projection_and_database_changes_refused) :-
    forall(member(G, ["kb_project(holds(nrp:a, nrp:b, nrp:c))", "kb_unproject(holds(_, _, _))",
                      "assertz(foo(1))", "retract(foo(_))", "with_graph(g, true)",
                      "kb_unload('ontology/shop')"]),
           refused(G, "check", "permission_error")),
    \+ catch(user:foo(_), _, fail).

test(unresolvable_call_refused) :-
    refused("G = shell(ls), call(G)", "check", "instantiation_error").

test(text_amplifiers_refused) :-
    refused("format(atom(_), '~*c', [100000000, 0'x])", "check", "permission_error"),
    refused("atom_concat(a, a, _)", "check", "permission_error").

test(endless_loop_cut_off) :-
    refused("repeat, fail", "run", "inference_limit_exceeded").

test(huge_term_cut_off) :-
    refused("length(_, 1000000000)", "run", "resource_error").

test(huge_answer_cut_off) :-
    safe_answers("numlist(1, 200000, L)", [max_json(10000)], Dict),
    Dict.error.type == "answer_too_large".

test(one_goal_only) :-
    refused("X = 1. shell(ls)", "parse", "syntax_error"),
    refused("foo(", "parse", "syntax_error").

test(json_text, [true(Xs-T == [1, 2]-true)]) :-
    safe_answer_json("between(1, 5, X)", [max_answers(2)], J),
    atom_json_dict(J, Back, [value_string_as(atom)]),
    maplist([A, X]>>get_dict('X', A, X), Back.answers, Xs),
    T = Back.truncated.

:- end_tests(sandbox).
