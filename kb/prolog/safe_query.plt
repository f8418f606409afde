:- begin_tests(safe_query, [setup(nrp_load_ontologies)]).
:- use_module(nrp, [nrp_load_ontologies/0]).
:- use_module(safe_query, [safe_answers/3, safe_answer_json/3]).
:- use_module(library(http/json), [atom_json_dict/3]).
:- use_module(library(lists), [member/2, numlist/3]).
:- use_module(library(apply), [maplist/3, foldl/4]).
:- use_module(library(yall), [(>>)/4, (>>)/5]).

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

%   A qualified list is checked goal by goal in its module (it was refused
%   with an instantiation error: the module got lost on the way).
test(kb_call_qualified_list, [true(Cs == ["http://w3id.org/nrp/shop#HangingProduct",
                                          "http://w3id.org/nrp/shop#HealingSalve"])]) :-
    answers("kb_call(user:[subclass_of(shop:'HealingSalve', C), subclass_of(C, shop:'HangingProduct')])",
            Answers),
    findall(C, member(_{'C': C}, Answers), Cs0),
    msort(Cs0, Cs),
    refused("kb_call(user:[true, shell(ls)])", "check", "permission_error").

test(shell_open_consult_halt_refused) :-
    forall(member(G, ["shell(ls)", "open('/etc/passwd', read, _)", "consult('/tmp/x')", "halt",
                      "tcp_socket(_)", "system:shell(ls)"]),
           refused(G, "check", "permission_error")).

test(projection_and_database_changes_refused) :-
    forall(member(G, ["kb_project(holds(nrp:a, nrp:b, nrp:c))", "kb_unproject(holds(_, _, _))",
                      "assertz(foo(1))", "retract(foo(_))", "with_graph(g, true)",
                      "kb_unload('ontology/shop')"]),
           refused(G, "check", "permission_error")),
    \+ current_predicate(user:foo/1).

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

test(flags_operators_loading_and_new_modules_refused) :-
    forall(member(G, ["set_prolog_flag(double_quotes, codes)", "op(700, xfx, ===>)",
                      "use_module(library(pengines))", "[library(lists)]", "nrp_new_module:true",
                      "findall(X, nrp_new_module:member(X, [1]), _)"]),
           refused(G, "check", "permission_error")),
    \+ current_module(nrp_new_module).

test(arithmetic_answers_as_usual) :-
    forall(member(Text-Var-Expected,
                  [ "X is 2^100 mod 7 + max(3, 4.5)"-'X'-6.5,
                    "maplist(is, [X, _], [1+1, 2*3])"-'X'-2,
                    "foldl([E, A0, A]>>(A is A0 + E), [1, 2, 3], 0, X)"-'X'-6,
                    "sum_list([1, 2*3, 4], X)"-'X'-11,
                    "aggregate_all(max(E), member(E, [1, 2+3, 4]), X)"-'X'-5,
                    "aggregate(sum(E), K^member(E-K, [1-a, 2-b]), X)"-'X'-3,
                    "findall(E, limit(1+1, member(E, [a, b, c])), X)"-'X'-[a, b],
                    "(3 < 2+2, 2*2 =:= 4, 1 =\\= 2 -> X = yes ; X = no)"-'X'-yes
                  ]),
           ( answers(Text, [A|_]),
             get_dict(Var, A, Value),
             (   Value == Expected -> true
             ;   atom(Expected), atom_string(Expected, Value) -> true
             ;   is_list(Expected), maplist([E1, V1]>>atom_string(E1, V1), Expected, Value)
             ) )).

test(a_long_product_is_cut_off_at_the_time_limit) :-
    numlist(1, 3000, L),
    foldl([_, A0, A]>>(A0 == "" -> A = "X" ; string_concat(A0, "*X", A)), L, "", Product),
    string_concat("X is 7^20000, Y is ", Product, Goal),
    safe_answers(Goal, [time_limit(1)], Dict),
    Dict.error.type == "time_limit_exceeded".

:- end_tests(safe_query).
