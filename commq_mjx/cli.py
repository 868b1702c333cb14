"""What every command line of the project shares: parsing with tyro into frozen dataclasses,
bad input reported in one line (`error: ...`, exit status 2, no traceback), Ctrl-C (or SIGTERM)
reported in one line (exit status 130, or 143), and the run-config options (`--config FILE`, `--agent` alias).

Host-side only (no JAX work here).
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import os
import sys
import threading
import typing
import warnings
from typing import Any, Callable, TypeVar

import tyro
from tyro import _errors as tyro_errors  # tyro has no public parse-error event: this private hook, pinned in pyproject
from tyro.constructors import ConstructorRegistry, StructTypeInfo

from commq_mjx.agents import aliases
from commq_mjx.config import deferred_checks
from commq_mjx.interrupts import (  # noqa: F401  (the commands' Ctrl-C handling, under its old names too)
    INTERRUPTED,
    STOP_SIGNALS,
    TERMINATED,
    Interrupted,
    call_interruptibly,
    check_interrupt,
    interrupted_status,
    interruptible,
    interruption,
)
from commq_mjx.launch import command_name, suggest
from commq_mjx.version import code_version

T = TypeVar("T")


class UsageError(ValueError):
    """Bad command-line input; the message is one line."""


VERSION_FLAG = "--version"
VERSION_HELP = "--version prints the version (commq_mjx X.Y.Z, with the git commit in a checkout) and exits."


def _description(cls, first: str | None = None) -> str:
    """The command's --help description: its docstring (tyro's default), `first` (examples and
    the everyday options, `help_first`) and the --version line, which tyro cannot list among the
    options (it is answered before tyro parses)."""
    own = inspect.getdoc(cls) if dataclasses.is_dataclass(cls) else None
    return "\n\n".join(p for p in (own, first, VERSION_HELP) if p)


def help_first(module: str, examples: list[tuple[str, str]], options: list[tuple[str, str]]) -> str:
    """The top of a command's --help: examples (arguments, what they do) spelled as the command
    `module` ('train.train') is started here, then the options a user types first; the rest
    follow in tyro's groups."""
    prog = suggest(module)
    ex = [f"{prog} {a}".rstrip() for a, _ in examples]
    wide, flag = max(map(len, ex)), max(len(f) for f, _ in options)
    lines = ["examples:"] + [f"    {e:<{wide}}  # {what}" for e, (_, what) in zip(ex, examples)]
    lines += ["", "everyday options (every option, in groups, below):"]
    lines += [f"    {f:<{flag}}  {what}" for f, what in options]
    return "\n".join(lines)


def _one_paragraph_per_line(text: str | None) -> str | None:
    return None if text is None else "\n\n".join(" ".join(p.split()) for p in text.split("\n\n"))


_HELP = ConstructorRegistry()
_INSIDE = threading.local()


@_HELP.struct_rule
def _joined_field_help(info: StructTypeInfo):
    """tyro keeps a field docstring's line break wherever the next line starts with anything but
    a letter, and a continuation line starts with its indentation: every source line break would
    survive into --help, which rewraps the pieces mid-sentence. This rule takes tyro's own spec of
    a struct and joins the lines of each field's help paragraphs, leaving the wrapping to tyro."""
    if getattr(_INSIDE, "on", False):
        return None  # the inner call: let tyro's own rules answer
    _INSIDE.on = True
    try:
        spec = ConstructorRegistry.get_struct_spec(info)
    finally:
        _INSIDE.on = False
    if spec is None or not hasattr(spec, "fields"):
        return spec
    hint = getattr(_INSIDE, "run_hint", None) if info.type in getattr(_INSIDE, "run_parts", ()) else None
    return dataclasses.replace(spec, fields=tuple(dataclasses.replace(
        f, helptext=_joined(f.helptext), type=_hinted(f.type, hint)) for f in spec.fields))


def _unannotated(hint) -> tuple[Any, tuple]:
    """(the type, its Annotated metadata) of a field's type hint."""
    if typing.get_origin(hint) is typing.Annotated:
        base, *extras = typing.get_args(hint)
        return base, tuple(extras)
    return hint, ()


def _hinted(typ, hint):
    """A field's type with --help's "(default: ...)" replaced by `hint` (a struct's own fields get theirs)."""
    if hint is None or dataclasses.is_dataclass(_unannotated(typ)[0]):
        return typ
    return typing.Annotated[typ, tyro.conf.arg(help_behavior_hint=hint)]


def _dataclasses_in(types) -> tuple[type, ...]:
    """The dataclasses `types` are made of, themselves included."""
    out: list[type] = []
    todo = list(types)
    while todo:
        cls = todo.pop()
        if cls in out:
            continue
        out.append(cls)
        hints = typing.get_type_hints(cls, include_extras=True)
        for f in dataclasses.fields(cls):
            base = _unannotated(hints[f.name])[0]
            if dataclasses.is_dataclass(base):
                todo.append(base)
    return tuple(out)


def _joined(helptext):
    if callable(helptext):
        return lambda: _one_paragraph_per_line(helptext())
    return _one_paragraph_per_line(helptext)


def _message(event: tyro_errors.ParseErrorEvent) -> str:
    """One line for a parse error tyro reports (it would draw a box of several)."""
    if isinstance(event, tyro_errors.InstantiationFailure):
        where = event.argument.display_name() if event.argument is not None else None
        return f"{where}: {_conversion(event.message)}" if where else event.message
    if isinstance(event, tyro_errors.UnrecognizedArgs):
        return _unrecognized(event.tokens)
    if isinstance(event, tyro_errors.InvalidChoice):
        # sorted (tyro's order is a set's), and no 'None': an Optional's None is the flag left out
        choices = tuple(sorted(c for c in event.choices if c != "None"))
        return (f"invalid choice {event.value!r} for {event.argument.display_name()}: "
                f"allowed one of {choices}")
    if isinstance(event, tyro_errors.BadValue):
        if event.offending_value is None:
            return f"{event.argument.display_name()} is missing a value"
        return f"{event.argument.display_name()} takes no value (got {event.offending_value!r})"
    if isinstance(event, tyro_errors.MissingArgs):
        names = (a.arg.display_name() for a in event.missing_arguments)
        return "missing " + ", ".join(n if n.startswith("-") else n.rpartition(".")[2].upper() for n in names)
    if isinstance(event, tyro_errors.MissingSubcommand):
        names = tuple(event.subcommand_spec.parser_from_name)
        got = f"got {event.found_token!r}" if event.found_token else "got none"
        return f"invalid command ({got}): allowed one of {names}"
    return f"the command line is invalid ({type(event).__name__}); see {event.prog} --help"


# Python's own words for a value that is not a number, and what the field allows instead.
_NOT_A_NUMBER = (("invalid literal for int() with base 10: ", "an integer"),
                 ("could not convert string to float: ", "a number"))


def _conversion(message: str) -> str:
    """`invalid literal for int() with base 10: 'abc'` -> `'abc' is invalid: allowed an integer`."""
    for words, allowed in _NOT_A_NUMBER:
        if message.startswith(words):
            return f"{message[len(words):]} is invalid: allowed {allowed}"
    return message


def _unrecognized(tokens: list[str]) -> str:
    """The line for tokens tyro did not take: a word after a bool flag is a bad value of that
    flag, and a flag close to a known one is likely its typo."""
    argv, bools = getattr(_INSIDE, "argv", ()), getattr(_INSIDE, "bools", set())
    for i, tok in enumerate(argv):
        flag, eq, value = tok.partition("=")
        if eq and flag in bools and value in tokens:  # --flag=maybe
            return f"{flag}={value!r} is invalid: allowed True or False"
        if i and tok in tokens and not tok.startswith("-") and argv[i - 1] in bools:
            return f"{argv[i - 1]}={tok!r} is invalid: allowed True or False"
    line = f"unrecognized options: {' '.join(tokens)}"
    names = [f[2:] for f in getattr(_INSIDE, "flags", ())]  # without "--", which every one shares
    near = ["--" + m for tok in tokens if tok.startswith("--")
            for m in difflib.get_close_matches(tok.split("=", 1)[0][2:], names, n=1)]
    return f"{line} (did you mean {' or '.join(dict.fromkeys(near))}?)" if near else line


def _raise_usage_error(event: tyro_errors.ParseErrorEvent) -> None:
    raise UsageError(" ".join(_message(event).split()))


def bool_flags(cls, prefix: str = "") -> set[str]:
    """The flags (with their aliases) of every plain bool field of a dataclass tree, or of every
    subcommand of a Union of them."""
    return _flags(cls, prefix, lambda base: base is bool)


def known_flags(cls) -> set[str]:
    """Every flag of a dataclass tree (or of the subcommands of a Union of them), with its aliases
    and the --no- form of a bool's: what a mistyped flag is compared with."""
    bools = bool_flags(cls)
    return _flags(cls, "", lambda base: True) | {
        "--" + (head + "." if head else "") + "no-" + name
        for head, _, name in (f[2:].rpartition(".") for f in bools)} | {"--help"}


def _flags(cls, prefix: str, keep: Callable[[Any], bool]) -> set[str]:
    if typing.get_origin(cls) is typing.Union:
        return set().union(*(_flags(_unannotated(c)[0], prefix, keep) for c in typing.get_args(cls)
                             if dataclasses.is_dataclass(_unannotated(c)[0])))
    hints = typing.get_type_hints(cls, include_extras=True)
    out = set()
    for f in dataclasses.fields(cls):
        base, extras = _unannotated(hints[f.name])
        if dataclasses.is_dataclass(base):
            name = next((getattr(e, "name", None) for e in extras if getattr(e, "name", None) is not None), f.name)
            out |= _flags(base, f"{prefix}{name}." if name else prefix, keep)
        elif keep(base):
            out.add("--" + (prefix + f.name).replace("_", "-"))
            for e in extras:
                out |= set(getattr(e, "aliases", None) or ())
    return out


def option_fields(cls, prefix: str = "") -> dict[str, str]:
    """Every flag of a dataclass tree (aliases included) -> its dotted field name."""
    hints = typing.get_type_hints(cls, include_extras=True)
    out = {}
    for f in dataclasses.fields(cls):
        base, extras = _unannotated(hints[f.name])
        if dataclasses.is_dataclass(base):
            out.update(option_fields(base, f"{prefix}{f.name}."))
            continue
        out["--" + (prefix + f.name).replace("_", "-")] = prefix + f.name
        for e in extras:
            out.update({alias: prefix + f.name for alias in getattr(e, "aliases", None) or ()})
    return out


def _explicit_bools(argv: list[str], flags: set[str]) -> list[str]:
    """`--flag True` / `--flag False` (the form of Optional[bool] options) -> `--flag` / `--no-flag`."""
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if tok in flags and nxt is not None and nxt.lower() in ("true", "false"):
            if nxt.lower() == "true":
                out.append(tok)
            else:
                head, _, name = tok[2:].rpartition(".")
                out.append("--" + (head + "." if head else "") + "no-" + name)
            i += 2
        else:
            out.append(tok)
            i += 1
    return out


def parse(cls: Callable[..., T], argv: list[str] | None, default: T | None = None, prog: str | None = None,
          known_only: bool = False, run_parts: tuple[type, ...] = (), run_hint: str | Callable[[str], str] = "",
          first: str | None = None) -> Any:
    """tyro.cli with the configs' own checks deferred (`config.validate` runs them after) and
    tyro's usage errors turned into UsageError; --help and --version print and exit 0. A bool option also
    takes an explicit value (`--safety-filter True`, `--exchange False`).
    With `known_only`, returns (parsed, unknown argv). The fields of the dataclasses `run_parts`
    (and of those they hold) show `run_hint` in --help instead of "(default: X)": their default is
    another run's, not the one the dataclass declares. `first`: what --help says before the
    options (`help_first`)."""
    bools = bool_flags(cls)
    argv = _explicit_bools(list(sys.argv[1:] if argv is None else argv), bools)
    if VERSION_FLAG in argv[:argv.index("--") if "--" in argv else None]:  # before any other check, as --help
        _answered(lambda: print(code_version()))
    # no `default` at all for None: tyro would offer a Union of subcommands a "none" one
    given = {} if default is None else {"default": default}
    _INSIDE.run_parts, _INSIDE.run_hint = _dataclasses_in(run_parts), run_hint
    _INSIDE.argv, _INSIDE.bools, _INSIDE.flags = argv, bools, known_flags(cls)  # for the error line
    try:
        for attempt in range(3):
            try:
                with deferred_checks(), tyro_errors.on_parse_error(_raise_usage_error), warnings.catch_warnings():
                    # a config file's wrong-typed value ('abc' for an int) is tyro's default here: it warns in
                    # two lines, then `validate` says it in the one line that names the field
                    warnings.filterwarnings("ignore", "The field .* but the default value", UserWarning)
                    return tyro.cli(cls, args=argv, prog=prog or command_name(), return_unknown_args=known_only,
                                    add_help=not known_only, registry=_HELP, description=_description(cls, first),
                                    **given)
            except BrokenPipeError:  # tyro writes to stdout only to answer --help (or completion), then exits 0
                _stdout_closed()
                raise SystemExit(0) from None
            except SystemExit as e:
                if e.code == 0:
                    _answered(lambda: None)
                raise
            except SystemError as e:
                # CPython 3.11 shares one AST recursion counter between threads (gh-106905): tyro's
                # docstring parsing can collide with a traceback another thread formats. Retry.
                if "recursion depth mismatch" not in str(e) or attempt == 2:
                    raise
    finally:
        _INSIDE.run_parts, _INSIDE.run_hint = (), ""
        _INSIDE.argv, _INSIDE.bools, _INSIDE.flags = (), set(), set()


def _answered(say: Callable[[], None]) -> None:
    """Prints an answer (--help, --version) and exits 0, also when the reader of stdout has gone
    before it was all written (`--help | head`): what it wanted, it read."""
    try:
        say()
        sys.stdout.flush()
    except BrokenPipeError:
        _stdout_closed()
    raise SystemExit(0)


def _stdout_closed() -> None:
    """The reader of stdout has gone: what stdout still buffers can never be written, and Python
    would report that at exit (a traceback, status 120). As Python's docs recommend for SIGPIPE,
    stdout is pointed at devnull."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def merge_repeated(argv: list[str], flags: tuple[str, ...]) -> list[str]:
    """`--arm A --arm B` -> `--arm A B` for options that take several values (tyro keeps only the
    last occurrence of a repeated flag, which would drop A without a word)."""
    out: list[str] = []
    at: dict[str, int] = {}
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok in flags:
            j = i + 1
            while j < len(argv) and not argv[j].startswith("--"):
                j += 1
            if tok in at:
                pos = at[tok]
                out[pos:pos] = argv[i + 1:j]
                for f in at:
                    if at[f] >= pos and f != tok:
                        at[f] += j - i - 1
                at[tok] += j - i - 1
            else:
                out += argv[i:j]
                at[tok] = len(out)
            i = j
        else:
            out.append(tok)
            i += 1
    return out


def flag_value(argv: list[str], flag: str) -> str | None:
    """The value given to `flag` in argv (`--flag V` or `--flag=V`), without parsing the rest."""
    for i, tok in enumerate(argv):
        if tok == flag and i + 1 < len(argv):
            return argv[i + 1]
        if tok.startswith(flag + "="):
            return tok.split("=", 1)[1]
    return None


def has_flag(argv: list[str], *flags: str) -> bool:
    return any(tok == f or tok.startswith(f + "=") for tok in argv for f in flags)


def apply_agent_alias(run, agent: str | None, argv: list[str]):
    """`--agent NAME` is short for `--learner.name L --learner.state S`; both at once must agree."""
    if agent is None:
        return run
    if agent not in aliases():
        raise UsageError(f"agent={agent!r} is invalid: allowed one of {tuple(aliases())}")
    name, state = aliases()[agent]
    for flag, want, got in (("--learner.name", name, run.learner.name), ("--learner.state", state, run.learner.state)):
        if has_flag(argv, flag) and got != want:
            raise UsageError(f"agent={agent!r} is invalid with {flag} {got}: --agent {agent} means {flag} {want}")
    return run.replace(**{"learner.name": name, "learner.state": state})


from commq_mjx.compile_cache import (  # noqa: E402, F401  (cli.*: the commands turn it on at start)
    CACHE_ENV,
    compilation_cache_dir,
    enable_compilation_cache,
)

# Interrupts are kept with their tracebacks: when Ctrl-C came while XLA compiled, freeing the
# frames it unwound can crash in XLA's destructors (a segfault once the line is printed).
_KEPT: list[BaseException] = []


def exit_process(code: int) -> None:
    """Ends a command's process with `code`. After Ctrl-C the interpreter's teardown, which
    would free what `_KEPT` holds (and tear XLA down under a helper thread of `call_interruptibly`
    that still compiles or waits), is skipped: the command has closed and removed what it had open by then."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        _stdout_closed()
    sys.stderr.flush()
    if code in (INTERRUPTED, TERMINATED):
        os._exit(code)
    sys.exit(code)


def run_command(main: Callable[[], int], errors: tuple[type, ...]) -> int:
    """Runs a command's body with the compilation cache on; an expected error (bad input,
    unreadable run) prints one line and returns 2, Ctrl-C one line and returns 130 (SIGTERM 143).
    A closed stdout (`| head`) ends it quietly: 0 after --help or --version, else 1 (Python's
    status for EPIPE), since the rest of the output was lost."""
    enable_compilation_cache()
    try:
        with interruptible():
            code = main()
        sys.stdout.flush()  # here a closed stdout can still be told from a failure
        return code
    except BrokenPipeError:  # an OSError: before `errors`
        _stdout_closed()
        return 1
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        _KEPT.append(e)
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return interrupted_status()
    except KeyboardInterrupt as e:
        _KEPT.append(e)
        print(f"error: interrupted ({interruption()}); this command's output was not written", file=sys.stderr)
        return interrupted_status()
    except errors as e:
        if _from_broken_pipe(e):  # a command's own error that wraps the closed stdout
            _stdout_closed()
            return 1
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return 2


def _from_broken_pipe(e: BaseException | None) -> bool:
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, BrokenPipeError):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())
