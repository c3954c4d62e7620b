"""Hypothesis fuzz of the ``ssins`` command line: any argv of a subcommand's own options with any values
(numbers at their edges, odd text, the sweep's bad files) ends in one of three ways: refused in one line
with exit 2 (nothing written), help on stdout with exit 0, or the command's work starting (the work
functions are stand-ins here: test_cli_sweep.WORK).  Never a traceback, a hang or another exit."""

import argparse

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_cli_sweep import run_case

from space_stable_ins import cli


def _commands(parser, prefix=()):
    """(tokens of a subcommand, its option strings) for every leaf parser."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [(prefix, sorted(s for a in parser._actions for s in a.option_strings if s.startswith("--")))]
    return [leaf for name, p in subs[0].choices.items() for leaf in _commands(p, (*prefix, name))]


COMMANDS = _commands(cli.build_parser())


numbers = st.sampled_from(["nan", "inf", "-inf", "0", "-0", "-1", "1e12", "1e308", "1e-320", "1e400",
                           "9" * 400, "0x10", "1_000", " 1", "1.5", "2"])
text = st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\0"), max_size=12)
odd = st.sampled_from(["", "-", "--", "default", "paper_168h", "tcp://", "a=b", "mechanization.x=[",
                       "caf\udce9", "x" * 300, "/", "/proc/x/y", "~", "."])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                    HealthCheck.function_scoped_fixture])
@given(st.data())
def test_any_command_line_is_refused_in_one_line_helped_or_started(sandbox, data):
    root, inputs = sandbox
    tokens, options = data.draw(st.sampled_from(COMMANDS), label="command")
    files = st.sampled_from(sorted(inputs.values()))
    value = st.one_of(numbers, text, odd, files)
    argv = list(tokens)
    for _ in range(data.draw(st.integers(0, 4), label="n options")):
        argv.append(data.draw(st.sampled_from(options) if options else odd, label="option"))
        if data.draw(st.booleans(), label="with a value"):
            argv.append(data.draw(value, label="value"))
    if data.draw(st.booleans(), label="positional"):
        argv.append(data.draw(value, label="positional value"))
    outcome, detail, _ = run_case(argv, root, root / "cwd")          # a hang: CASE_TIMEOUT_S
    helped = outcome == "code" and detail.startswith("exit 0")
    assert outcome in ("ok", "work") or helped, (argv, outcome, detail)
