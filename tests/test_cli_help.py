"""A CLI that explains itself: help on every argument, examples that parse, exit codes, "did you mean"."""

from __future__ import annotations

import argparse
import shlex

import pytest

from bench.cli import build_parser
from bench.cli.common import EXIT_CODES_HELP
from tests.test_bad_inputs import call_cli


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    return dict(build_parser().subcommands)


def _examples(parser: argparse.ArgumentParser) -> list[str]:
    text = parser.epilog or ""
    block = text.split("examples:\n", 1)[1].split("\n\n", 1)[0] if "examples:\n" in text else ""
    return [line.split("  #")[0].strip() for line in block.splitlines() if line.strip().startswith("bench ")]


def test_every_argument_and_option_of_every_subcommand_has_help():
    parser = build_parser()
    missing = []
    for name, sub in [("bench", parser), *_subcommands().items()]:
        for action in sub._actions:
            if isinstance(action, argparse._SubParsersAction):
                missing += [f"bench {c.dest}" for c in action._choices_actions if not c.help]
                continue
            if not action.help or action.help == argparse.SUPPRESS:
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, f"no help text: {missing}"


@pytest.mark.parametrize("name", sorted(_subcommands()))
@pytest.mark.slow
def test_each_subcommand_help_shows_examples_of_itself_that_parse_and_points_to_the_exit_codes(name, capsys):
    sub = _subcommands()[name]
    examples = _examples(sub)
    assert examples, f"bench {name} --help has no examples"
    for line in examples:
        argv = shlex.split(line)[1:]
        assert argv[0] == name, line
        try:
            build_parser().parse_args(argv)  # an example that no longer parses exits 2 here
        except SystemExit as exc:  # `--fault list` lists and exits 0
            assert exc.code == 0, line
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([name, "--help"])
    assert exc.value.code == 0
    shown = capsys.readouterr().out
    assert "examples:" in shown and "`bench --help`" in shown
    assert EXIT_CODES_HELP.splitlines()[1] not in shown, "the exit-code table belongs in `bench --help` only"


def test_top_level_help_documents_every_exit_code_and_its_examples_parse(capsys):
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["--help"])
    shown = capsys.readouterr().out
    for code in ("0", "2", "3", "4", "5", "128+N"):
        assert any(line.split()[:1] == [code] for line in shown.splitlines()), f"exit code {code} not in --help"
    for line in _examples(parser):
        argv = shlex.split(line)[1:]
        if argv[-1] != "--help" and argv[0] != "COMMAND":
            build_parser().parse_args(argv)


def test_readme_documents_the_same_exit_codes():
    from tests.conftest import ROOT

    readme = (ROOT / "README.md").read_text()
    for line in EXIT_CODES_HELP.splitlines()[1:]:
        code = line.split()[0] if line[2:3] != " " else None
        if code:
            assert f"| `{code}` |" in readme, f"exit code {code} missing from the README's table"


def test_fault_list_names_every_setup_with_what_it_does(capsys):
    from drivers.faults import NAMED_SETUPS

    for command in (["run", "x.yaml"], ["sim"]):
        with pytest.raises(SystemExit) as exc:
            build_parser().parse_args([*command, "--fault", "list"])
        assert exc.value.code == 0
        lines = capsys.readouterr().out.splitlines()
        for name, events in NAMED_SETUPS.items():
            row = next((ln for ln in lines if ln.split()[:1] == [name]), None)
            assert row is not None, f"{name} not listed"
            assert events[0][0].replace("_", " ") in row  # says what it injects


def test_an_unknown_fault_setup_is_refused_with_the_closest_name(tmp_path, capsys):
    runs = tmp_path / "runs"
    rc, err = call_cli(["run", "procedures/smoke.yaml", "--sim", "--runs", str(runs), "--fault", "lossy-dq"], capsys)
    assert rc == 2
    assert "did you mean 'lossy-daq'?" in err and "--fault list" in err, err
    assert not runs.exists()


def test_a_mistyped_subcommand_or_option_gets_a_did_you_mean(capsys):
    with pytest.raises(SystemExit) as exc:
        call_cli(["stauts", "x"], capsys)
    assert exc.value.code == 2
    assert "did you mean 'status'?" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        call_cli(["plan", "procedures/smoke.yaml", "--josn"], capsys)
    assert exc.value.code == 2
    assert "did you mean '--json'?" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        call_cli(["plan", "procedures/smoke.yaml", "--zzzzzz"], capsys)
    assert "did you mean" not in capsys.readouterr().err  # nothing close: no guess


@pytest.mark.parametrize(
    "text, typo, meant",
    [
        (
            (
                "procedure: p\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
                "sweep: {rates_dps: [0], setle: 1 s, dwell: 2 s}\n"
            ),
            "setle",
            "settle",
        ),
        (
            "procedure: p\ntemperature_c: [25]\nsoak: {duration: 1 min}\nsweep: {rates_dps: [0], dwell: 2 s}\n",
            "temperature_c",
            "temperatures_c",
        ),
    ],
)
def test_an_unknown_procedure_key_gets_the_closest_known_key(text, typo, meant, tmp_path, capsys):
    proc = tmp_path / "p.yaml"
    proc.write_text(text)
    rc, err = call_cli(["plan", str(proc)], capsys)
    assert rc == 2
    assert f"unknown key '{typo}'" in err and f"did you mean '{meant}'?" in err, err
    assert "p.yaml:" in err


def test_did_you_mean_offers_nothing_for_a_word_unlike_any_key():
    from bench.core.schema import did_you_mean

    assert did_you_mean("qqqq", ["settle", "dwell"]) == ""
    assert did_you_mean("dwel", ["settle", "dwell"]) == " (did you mean 'dwell'?)"


def test_an_abbreviated_option_is_refused_with_the_option_it_starts(tmp_path, capsys):
    runs = tmp_path / "runs"
    with pytest.raises(SystemExit) as exc:
        call_cli(["run", "procedures/smoke.yaml", "--sim", "--runs", str(runs), "--time-scal", "100"], capsys)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments: --time-scal" in err and "did you mean '--time-scale'?" in err, err
    assert not runs.exists()


def test_no_parser_of_any_subcommand_or_verb_takes_abbreviations():
    parsers, seen = [build_parser()], []
    while parsers:
        p = parsers.pop()
        seen.append(p.prog)
        assert p.allow_abbrev is False, p.prog
        parsers += [c for a in p._actions if isinstance(a, argparse._SubParsersAction) for c in a.choices.values()]
    assert "bench lot add" in seen, seen
