:- module(query_server,
    [ query_server/1,         % +Options
      query_server_main/0
    ]).
/** <module> The query service: untrusted goals answered concurrently, each in a thread of its own

The HTTP service (`api/server.py`, through `kb/query_service.py`) starts
this file as a child process of its own, so that no query can touch the
service's own knowledge base or stall it:

```
swipl -q -g query_server:query_server_main -t 'halt(1)' kb/prolog/query_server.pl -- \
      --snapshot=/tmp/nrp-q-x/kb.snapshot --threads=16 --backlog=64
```

It restores the knowledge base from a snapshot (graphs.pl kb_save/1),
imports the libraries a query may use (safe_query:query_libraries/1) into
`user`, links every predicate that loaded code calls (autoload_all/0), turns
autoloading off, and then answers requests, one JSON object
per line on standard input, with one line per reply on standard output:
the request's `id`, a space and a JSON object, in the order they finish:

```
{"id": 7, "goal": "subclass_of(X, nrp:'Hook')", "max_answers": 10, "time_limit": 5,
 "inference_limit": 10000000}
7 {"answers": [{"X": "http://..."}], "truncated": false}
8 {"error": {"type": "busy", "stage": "queue", "message": "...", "term": ""}}
```

The first line it writes is `0 {"ready": true, "threads": N, "backlog": M}`.
Each request is answered by safe_query:safe_answers/3 in a fresh thread
with its own limits; at most `threads` run at once and `backlog` more
wait; beyond that a request is answered `busy` at once. End of input
stops the service.

A tripwire checks after every query that the process is as it started
(no file loaded, no operator or syntax flag of `user` changed, autoloading
still off); should a query ever have changed it, the service reports it
on standard error and exits with status 3, so that its parent starts a
fresh one.
*/

:- use_module(user:nrp).               % queries run in user, with all of the KB's predicates
:- use_module(nrp, [kb_restore/1]).
:- use_module(safe_query, [safe_answers/3, query_libraries/1]).
:- use_module(library(http/json), [atom_json_dict/3, json_write_dict/3]).
:- use_module(library(main), [argv_options/3]).
:- use_module(library(option), [option/2, option/3]).
:- use_module(library(apply), [maplist/2]).
:- use_module(library(lists), [member/2, nth1/3]).
:- use_module(library(readutil), [read_line_to_string/2]).
:- use_module(library(aggregate), [aggregate_all/3]).
:- use_module(library(yall), [(>>)/3]).
:- use_module(library(prolog_autoload), [autoload_all/0]).

%!  query_server_main is det.
%
%   query_server/1 with the options of the command line (`--snapshot=F`,
%   `--threads=N`, `--backlog=M`).

query_server_main :-
    current_prolog_flag(argv, Argv),
    argv_options(Argv, _, Options),
    query_server(Options).

%!  query_server(+Options) is det.
%
%   Serve requests from standard input until it ends. Options:
%   snapshot(File) (required), threads(N) [16], backlog(M) [64].

query_server(Options) :-
    option(snapshot(File), Options),
    option(threads(Threads), Options, 16),
    option(backlog(Backlog), Options, 64),
    kb_restore(File),
    query_libraries(Libraries),
    maplist([L]>>use_module(user:L), Libraries),
    autoload_all,                       % link what loaded code calls, then load nothing more
    set_prolog_flag(autoload, false),
    fingerprint(Fingerprint),
    set_stream(user_input, encoding(utf8)),
    set_stream(user_output, encoding(utf8)),
    message_queue_create(Jobs),
    flag(query_server_pending, _, 0),
    forall(between(1, Threads, _),
           thread_create(slot(Jobs, Fingerprint), _, [detached(true)])),
    send(0, _{ready: true, threads: Threads, backlog: Backlog}),
    Capacity is Threads + Backlog,
    serve(Jobs, Capacity).

serve(Jobs, Capacity) :-
    read_line_to_string(user_input, Line),
    (   Line == end_of_file
    ->  halt(0)
    ;   catch(dispatch(Line, Jobs, Capacity), E, print_message(error, E)),
        serve(Jobs, Capacity)
    ).

%   dispatch(+Line, +Jobs, +Capacity): queue the request of Line, or
%   answer it `busy` when Capacity requests are pending already.
dispatch(Line, Jobs, Capacity) :-
    atom_json_dict(Line, Request, [value_string_as(string)]),
    get_dict(id, Request, Id), integer(Id), Id > 0,
    request_options(Request, Options),
    with_mutex(query_server_pending,
               ( flag(query_server_pending, N, N),
                 (   N < Capacity
                 ->  flag(query_server_pending, _, N + 1), Queued = true
                 ;   Queued = false
                 ))),
    (   Queued == true
    ->  thread_send_message(Jobs, job(Id, Request.goal, Options))
    ;   format(string(Msg), "~D queries are running or waiting: try again in a moment", [Capacity]),
        send(Id, _{error: _{type: "busy", stage: "queue", message: Msg, term: ""}})
    ).

request_options(Request, Options) :-
    findall(Option,
            ( member(Key, [max_answers, time_limit, inference_limit]),
              get_dict(Key, Request, Value),
              Option =.. [Key, Value] ),
            Options).

%   slot(+Jobs, +Fingerprint): answer queued requests one after the
%   other, each in a thread of its own (safe_answers/3).
slot(Jobs, Fingerprint) :-
    thread_get_message(Jobs, job(Id, Goal, Options)),
    safe_answers(Goal, Options, Dict),
    send(Id, Dict),
    with_mutex(query_server_pending, flag(query_server_pending, N, N - 1)),
    check_fingerprint(Fingerprint),
    slot(Jobs, Fingerprint).

send(Id, Dict) :-
    with_mutex(query_server_output,
               ( format(user_output, "~d ", [Id]),
                 json_write_dict(user_output, Dict, [width(0)]),
                 nl(user_output),
                 flush_output(user_output) )).

		 /*******************************
		 *           TRIPWIRE           *
		 *******************************/

%   fingerprint(-Fingerprint): what no query may change: the files
%   loaded, the operators and syntax flags of `user`, autoloading.
fingerprint(fingerprint(Files, Ops, Flags, Autoload)) :-
    aggregate_all(count, source_file(_), Files),
    findall(op(P, T, N), current_op(P, T, user:N), Ops0),
    msort(Ops0, Ops),
    findall(F-V, ( member(F, [double_quotes, back_quotes, var_prefix, rational_syntax,
                              character_escapes]),
                   @(current_prolog_flag(F, V), user) ),
            Flags),
    current_prolog_flag(autoload, Autoload).

check_fingerprint(Fingerprint) :-
    fingerprint(Now),
    (   Now == Fingerprint
    ->  true
    ;   Now =.. [_|Parts], Fingerprint =.. [_|Expected],
        findall(What, ( nth1(I, [files_loaded, operators, syntax_flags, autoload], What),
                        nth1(I, Parts, P), nth1(I, Expected, E), P \== E ),
                Changed),
        format(user_error, "query service: a query changed the process (~w); \c
                            exiting so that a fresh one starts~n", [Changed]),
        halt(3)
    ).
