:- module(hygiene,
    [ hygiene_main/1,             % +File
      hygiene_problems/2          % +File, -Problems
    ]).
/** <module> Source hygiene of the knowledge base's Prolog files

tests/test_prolog.py runs this once per file of kb/prolog (and of
kb/prolog/tests), each time in a fresh swipl:

```
swipl -q -g "hygiene:hygiene_main('kb/prolog/tf.pl')" -t 'halt(2)' kb/prolog/tests/hygiene.pl
```

The file, and its plunit file (`tf.plt`) if there is one, are loaded with
autoloading off, so that they must import every library predicate they
call. Then:

  - loading printed no warning and no error;
  - list_undefined/1 (library(check)) finds no undefined predicate in any
    module, test units included;
  - list_cross_module_calls/1 finds no `Module:Goal` call to a predicate
    that Module does not export (nor declare public or multifile);
  - a module file's module is named after the file (`tf.pl`: `tf`);
  - every use_module/1,2 directive of a module file or a test file names
    what it imports (use_module/2), except `use_module(user:File)`, which
    makes File's exports the toplevel's on purpose; reexport/1 (a façade
    such as nrp.pl) is allowed;
  - every exported predicate has a PlDoc comment with a mode line (`%!`);
  - no yall lambda `Params>>Body` shares a variable with its clause
    without declaring it (`\X^`, `Free/Params>>Body`): once library(yall)
    is loaded, lambdas are compiled and such a variable is no longer
    shared (a fresh one each call), while called uncompiled it is copied:
    the lambda's meaning would depend on the load order.

hygiene_main/1 prints the problems found and halts with status 0 (none)
or 1.
*/

:- use_module(library(check), [list_undefined/1, list_cross_module_calls/1]).
:- use_module(library(plunit), []).
:- use_module(library(pldoc), [doc_collect/1]).
:- use_module(library(pldoc/doc_process), [doc_comment/4]).
:- use_module(library(apply), [exclude/3, include/3, maplist/3, foldl/4]).
:- use_module(library(occurs), [sub_term/2]).
:- use_module(library(lists), [member/2, append/2]).

:- dynamic message_seen/2.          % message_seen(Kind, Lines)
:- dynamic collecting/0.

:- multifile user:message_hook/3.

user:message_hook(Term, Kind, Lines) :-
    collecting,
    memberchk(Kind, [warning, error]),
    (   allowed(Term)
    ->  true
    ;   assertz(message_seen(Kind, Lines))
    ).

%   allowed(+Message): a warning that is no problem of ours.
%
%   library(main) declares (prolog:called_by/2) that argv_options/3 calls
%   opt_type/3, opt_help/2 and opt_meta/2 of its caller; they are optional
%   hooks, and query_server.pl defines none (unguided option parsing).
allowed(check(undefined_procedures, Grouped)) :-
    exclude(optional_hook, Grouped, []).

optional_hook(PI-_) :-
    PI = _:Name/Arity,
    memberchk(Name/Arity, [opt_type/3, opt_help/2, opt_meta/2]).

%!  hygiene_main(+File) is det.
%
%   Check File (see the module documentation), print each problem on
%   standard error and halt: with status 0 if there is none, else 1.

hygiene_main(File) :-
    catch(hygiene_problems(File, Problems), E, Problems = [raised(E)]),
    (   Problems == []
    ->  format(user_error, "~w: clean~n", [File]),
        halt(0)
    ;   forall(member(P, Problems), show_problem(File, P)),
        halt(1)
    ).

show_problem(File, message(Kind, Lines)) :- !,
    format(user_error, "~w: ~w while loading or checking:~n", [File, Kind]),
    print_message_lines(user_error, '    ', Lines).
show_problem(File, Problem) :-
    format(user_error, "~w: ~q~n", [File, Problem]).

%!  hygiene_problems(+File, -Problems) is det.
%
%   Problems lists what is wrong with the Prolog file File and its plunit
%   file: `message(Kind, Lines)` for a warning or error printed while
%   loading or checking, `module_name(Module, Expected)`,
%   `no_import_list(Directive)`, `undocumented(Module:Name/Arity)`.
%   Loads File (in this process, which should be a fresh one) with
%   autoloading off.

hygiene_problems(File0, Problems) :-
    absolute_file_name(File0, File, [file_type(prolog), access(read)]),
    doc_collect(true),
    set_prolog_flag(autoload, false),
    setup_call_cleanup(assertz(collecting),
                       ( load_with_tests(File, TestFile),
                         list_undefined([module_class([user, test])]),
                         list_cross_module_calls([module_class([user, test])])
                       ),
                       retractall(collecting)),
    findall(message(Kind, Lines), message_seen(Kind, Lines), Messages),
    file_module(File, Module),
    module_name_problems(File, Module, P1),
    import_problems(File, Module, P2),
    (   TestFile == none -> P3 = [] ; import_problems(TestFile, test, P3) ),
    doc_problems(Module, P4),
    lambda_problems(File, Module, P5),
    (   TestFile == none -> P6 = [] ; lambda_problems(TestFile, test, P6) ),
    append([Messages, P1, P2, P3, P4, P5, P6], Problems).

%   load_with_tests(+File, -TestFile): load File into user, then its plunit
%   file (none if there is none), the way load_test_files/1 does.
load_with_tests(File, TestFile) :-
    load_files(user:File, []),
    file_name_extension(Base, _, File),
    file_name_extension(Base, plt, Plt),
    (   exists_file(Plt)
    ->  use_module(user:library(plunit)),     % as the autoloader would for begin_tests/1
        load_files(user:Plt, [if(changed), imports([])]),
        TestFile = Plt
    ;   TestFile = none
    ).

%   file_module(+File, -Module): the module File defines, or `user` for a
%   file without a module declaration (a script).
file_module(File, Module) :-
    (   module_property(M, file(File))
    ->  Module = M
    ;   Module = user
    ).

module_name_problems(_, user, []) :- !.
module_name_problems(File, Module, Problems) :-
    file_base_name(File, Name),
    file_name_extension(Expected, _, Name),
    (   Module == Expected
    ->  Problems = []
    ;   Problems = [module_name(Module, Expected)]
    ).

%   import_problems(+File, +Module, -Problems): the use_module/1
%   directives of File, read with Module's operators (test files: those
%   of user and the KB, which their units import). A script's imports
%   (Module user) are the toplevel's: any will do.
import_problems(_, user, []) :- !.
import_problems(File, Module, Problems) :-
    read_module(Module, ReadIn),
    findall(no_import_list(D),
            ( file_directive(File, ReadIn, D),
              unlisted_import(D) ),
            Problems).

read_module(test, user) :- !.
read_module(Module, Module).

unlisted_import(use_module(Spec)) :-
    Spec \= user:_.
unlisted_import(ensure_loaded(_)).

file_directive(File, Module, Directive) :-
    file_term(File, Module, (:- Directive), _).

%   file_term(+File, +Module, -Term, -VariableNames) is nondet: the terms
%   of File, read with the operators of Module.
file_term(File, Module, Term, Names) :-
    setup_call_cleanup(
        open(File, read, In),
        read_terms(In, Module, Terms),
        close(In)),
    member(Term-Names, Terms).

read_terms(In, Module, Terms) :-
    (   catch(read_term(In, Term0, [module(Module), syntax_errors(quiet),
                                    variable_names(Names0)]), _, fail)
    ->  Term = Term0, Names = Names0
    ;   Term = skip, Names = []
    ),
    (   Term == end_of_file
    ->  Terms = []
    ;   Terms = [Term-Names|Rest],
        read_terms(In, Module, Rest)
    ).

%   doc_problems(+Module, -Problems): every export of Module has a PlDoc
%   comment with a mode line, where it is defined (a façade's re-exports
%   are documented in the modules they come from).
doc_problems(user, []) :- !.
doc_problems(Module, Problems) :-
    module_property(Module, exports(Exports)),
    findall(undocumented(Def:PI),
            ( member(PI, Exports),
              defining_module(Module, PI, Def),
              Def == Module,
              undocumented(Def, PI) ),
            Problems).

defining_module(Module, Name/Arity, Def) :-
    functor(Head, Name, Arity),
    (   predicate_property(Module:Head, imported_from(From))
    ->  Def = From
    ;   Def = Module
    ).

undocumented(Module, PI) :-
    \+ ( doc_comment(Module:PI, _, _, Comment),
         sub_string(Comment, 0, _, _, "%!") ).

%   lambda_problems(+File, +Module, -Problems): lambdas of File's clauses
%   that share undeclared variables with their clause.
lambda_problems(File, Module, Problems) :-
    read_module(Module, ReadIn),
    findall(lambda_shares(File:Line, Shared, Lambda),
            ( file_term(File, ReadIn, Clause, Names),
              Clause \= (:- _),
              sub_term(Lambda, Clause),
              compound(Lambda), Lambda = (Params>>Body),
              is_list(Params),
              term_variables(Params-Body, LambdaVars),
              vars_outside_lambdas(Clause, [], Outside),
              include(var_in(Outside), LambdaVars, SharedVars),
              SharedVars \== [],
              maplist(var_name(Names), SharedVars, Shared),
              clause_line(File, Clause, Line) ),
            Problems).

var_in(Vars, V) :-
    member(X, Vars), X == V, !.

var_name(Names, V, Name) :-
    (   member(Name=X, Names), X == V -> true ; Name = '_' ).

%   vars_outside_lambdas(+Term, +Vars0, -Vars): the variables of Term
%   outside its lambdas (a variable in two lambdas only is each one's own).
vars_outside_lambdas(T, Vs, [T|Vs]) :- var(T), !.
vars_outside_lambdas(_>>_, Vs, Vs) :- !.
vars_outside_lambdas(T, Vs0, Vs) :-
    compound(T), !,
    compound_name_arguments(T, _, Args),
    foldl(vars_outside_lambdas, Args, Vs0, Vs).
vars_outside_lambdas(_, Vs, Vs).

clause_line(File, Clause, Line) :-
    (   Clause = (Head :- _) -> true ; Head = Clause ),
    (   callable(Head), functor(Head, Name, Arity) -> Line = Name/Arity ; Line = File ).
