:- module(bridge,
    [ answer_json/4,         % +GoalText, +MaxAnswers, +TimeLimit, -Json
      term_json/2,           % +Term, -JsonDict
      error_dict/2           % +Error, -Dict
    ]).
/** <module> The Prolog side of the Python bridge

Python sends a goal as text and gets one JSON document back, so the
boundary is one string each way:

```
{"answers": [{"X": "http://w3id.org/nrp/shop#HealingSalve"}, ...],
 "truncated": false}
{"error": {"type": "existence_error", "message": "class `...' does not exist",
           "term": "error(existence_error(class, ...), _)"}}
```

Values: IRIs (and `Prefix:Local` terms) as full IRI strings, numbers as
numbers, strings and other atoms as strings, lists as arrays, unbound
variables as null, other compound terms as `{"functor": F, "args": [...]}`.
*/

:- use_module(library(http/json), [json_write_dict/3]).
:- use_module(library(time), [call_with_time_limit/2]).
:- use_module(library(apply), [include/3, maplist/3]).
:- use_module(library(lists), [append/3]).
:- use_module(library(solution_sequences), [limit/2]).
:- use_module(library(semweb/rdf11), [rdf_current_prefix/2, op(110, xfx, @), op(650, xfx, ^^)]).

%!  answer_json(+GoalText, +MaxAnswers, +TimeLimit, -Json) is det.
%
%   Parse GoalText in module `user`, collect at most MaxAnswers solutions
%   within TimeLimit seconds of CPU time, and unify Json with the JSON
%   text of the answers (an object with key `answers`, each a dict from
%   variable name to value) or of the error. Never fails or raises.

answer_json(GoalText, Max, TimeLimit, Json) :-
    catch(answers(GoalText, Max, TimeLimit, Dict), Error, error_dict(Error, Dict)),
    with_output_to(string(Json),
                   json_write_dict(current_output, Dict, [width(0)])).

answers(GoalText, Max, TimeLimit, _{answers: Answers, truncated: Truncated}) :-
    term_string(Goal, GoalText, [variable_names(Bindings), module(user)]),
    Limit is Max + 1,
    call_with_time_limit(TimeLimit,
        findall(Answer,
                limit(Limit, ( user:Goal, bindings_dict(Bindings, Answer) )),
                All)),
    (   length(All, N), N > Max
    ->  length(Answers, Max), append(Answers, _, All), Truncated = true
    ;   Answers = All, Truncated = false
    ).

bindings_dict(Bindings, Dict) :-
    include(named_variable, Bindings, Named),
    maplist(binding_pair, Named, Pairs),
    dict_pairs(Dict, _, Pairs).

named_variable(Name=_) :- \+ sub_atom(Name, 0, _, _, '_').

binding_pair(Name=Value, Name-Json) :- term_json(Value, Json).

%!  term_json(+Term, -Json) is det.
%
%   Json is the JSON value (as used by json_write_dict/3) for Term.

term_json(V, null) :- var(V), !.
term_json('$VAR'(Name), S) :- !, format(string(S), "~W", ['$VAR'(Name), [numbervars(true)]]).
term_json(V, V) :- number(V), !.
term_json(V, V) :- string(V), !.
term_json(V, S) :- atom(V), !, atom_string(V, S).
term_json(V^^_, J) :- !, term_json(V, J).
term_json(V@_, J) :- !, term_json(V, J).
term_json(P:L, S) :- atom(P), atom(L), rdf_current_prefix(P, NS), !,
    atomic_list_concat([NS, L], A), atom_string(A, S).
term_json(L, J) :- is_list(L), !, maplist(term_json, L, J).
term_json(T, _{functor: F, args: Args}) :-
    compound_name_arguments(T, Name, As),
    atom_string(Name, F),
    maplist(term_json, As, Args).

%!  error_dict(+Error, -Dict) is det.
%
%   Dict is the JSON object of the exception term Error:
%   `_{error: _{type: Type, message: Message, term: TermText}}` with the
%   formal error's name, Prolog's own message and the term as printed.

error_dict(Error, _{error: _{type: Type, message: Message, term: TermText}}) :-
    error_type(Error, Type),
    message_to_codes_safe(Error, Message),
    with_output_to(string(TermText),
                   print(Error)).

error_type(time_limit_exceeded, "time_limit_exceeded") :- !.
error_type(error(Formal, _), Type) :- compound(Formal), !,
    compound_name_arity(Formal, Name, _), atom_string(Name, Type).
error_type(error(Formal, _), Type) :- atom(Formal), !, atom_string(Formal, Type).
error_type(_, "exception").

message_to_codes_safe(Error, Message) :-
    (   catch(message_lines_text(Error, Text), _, fail)
    ->  split_string(Text, "", " \n", [Message])
    ;   with_output_to(string(Message), print(Error))
    ).

message_lines_text(Term, Text) :-
    prolog:translate_message(Term, Lines, []),
    with_output_to(string(Text), print_message_lines(current_output, '', Lines)).
