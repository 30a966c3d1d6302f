"""Bad flag values of `run`, `bench`, `eval`, `calibrate-contact`, `train`, `dataset` and `watch` are refused
(exit 2, the flag named) before anything starts;
`bench latency` judges its p99s against README's targets; `eval puncture` honours `--connect`."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from rvc_bt.bench.latency import P99_TARGET_MS, latency_verdict
from rvc_bt.bench.mpc_bench import bench_mpc
from rvc_bt.cli import build_parser, main
from rvc_bt.errors import UsageError

ROOT = Path(__file__).resolve().parents[1]
TREE = str(ROOT / "trees/navigate_only.yaml")
FAST_S = 1.0  # a refusal parses flags only; starting a simulator takes seconds


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run the CLI in-process; assert exit 2 within FAST_S; return stderr."""
    began = time.perf_counter()
    code = main(argv)
    elapsed = time.perf_counter() - began
    err = capsys.readouterr().err
    assert code == 2, err
    assert elapsed < FAST_S, f"took {elapsed:.2f} s: the check did not come first"
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(("flags", "words"), [
    (["--max-duration", "nan"], "--max-duration nan"),
    (["--max-duration", "-1"], "--max-duration -1"),
    (["--max-duration", "0"], "--max-duration 0"),
    (["--max-duration", "inf"], "--max-duration inf"),
    (["--motion", "abc"], "--motion 'abc'"),
    (["--motion", "50,99"], "--motion '50,99'"),
    (["--seed", "-1"], "--seed -1"),
    # a value list starting with a minus sign reaches the flag's own check (argparse took it for an option)
    (["--motion", "-5,0.3"], "--motion '-5,0.3': expected amplitude 0..1000 µm"),
    # an external simulator's eye moves as it was started: --motion here would be silently ignored
    (["--motion", "50,0.3", "--connect", "tcp/127.0.0.1:7999"],
     "--motion 50,0.3: eye motion belongs to the simulator; with --connect start it as `rvc-bt sim --motion"),
    # the embedded simulator refused these unseen: "did not become ready", exit 1 (review, session 17)
    (["--ns", "a b"], "--ns: namespace 'a b': contains forbidden characters"),
    (["--ns", ""], "--ns: namespace: expected a non-empty string"),
    (["--console", "99999"], "--console 99999: expected a port 0..65535"),
], ids=["duration-nan", "duration-negative", "duration-zero", "duration-inf", "motion-malformed",
        "motion-out-of-range", "seed-negative", "motion-negative-list", "motion-with-connect", "ns-space",
        "ns-empty", "console-port"])
def test_run_refuses_bad_values_before_a_simulator_starts(flags: list[str], words: str, nothing_starts: list[str],
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    err = _refused(["run", TREE, "--no-record", *flags], capsys)
    assert words in err
    assert nothing_starts == []


def test_run_refuses_record_together_with_no_record(nothing_starts: list[str],
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:  # argparse's own refusal, exit 2 like ours
        main(["run", TREE, "--no-record", "--record", "x.mcap"])
    assert info.value.code == 2
    assert "argument --record: not allowed with argument --no-record" in capsys.readouterr().err
    assert nothing_starts == []


@pytest.mark.parametrize(("argv", "words"), [
    (["mpc", "--procedures", "0"], "--procedures 0"),
    (["mpc", "--horizon", "0"], "--horizon 0"),
    (["mpc", "--seed", "-1"], "--seed -1"),
    (["sim", "--duration", "nan"], "--duration nan"),
    (["sim", "--duration", "-1"], "--duration -1"),
    (["sim", "--repeat", "0"], "--repeat 0"),
    (["trials", "--trials", "0"], "--trials 0"),
    (["trials", "--workers", "0"], "--workers 0"),
    (["trials", "--motion", "abc"], "--motion 'abc'"),
    (["latency", "--trials", "0"], "--trials 0"),
    (["soak", "--trials", "0"], "--trials 0"),
    (["soak", "--trials", "1"], "--trials 1: expected an integer >= 2"),  # no growth after one trial to measure
    # a flag the chosen bench does not read is refused, not silently ignored
    (["mpc", "--tree", "trees/x.yaml", "--workers", "2"],
     "bench mpc does not use --tree (used by bench trials, latency, soak), --workers (used by bench trials)"),
    (["sim", "--trials", "3"], "bench sim does not use --trials"),
    (["mpc", "--set", "lower.speed_mm_s=0.05"], "bench mpc does not use --set (used by bench trials)"),
    (["latency", "--motion", "5,0.3"], "bench latency does not use --motion (used by bench trials)"),
    (["soak", "--no-record"], "bench soak does not use --no-record"),
    (["trials", "--duration", "5"], "bench trials does not use --duration (used by bench sim)"),
], ids=["mpc-procedures", "mpc-horizon", "mpc-seed", "sim-duration-nan", "sim-duration-negative", "sim-repeat",
        "trials-trials", "trials-workers", "trials-motion", "latency-trials", "soak-trials", "soak-one-trial",
        "mpc-unused",
        "sim-unused", "mpc-set", "latency-unused", "soak-unused", "trials-unused"])
def test_bench_refuses_bad_values_before_measuring(argv: list[str], words: str, nothing_starts: list[str],
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    err = _refused(["bench", *argv], capsys)
    assert words in err
    assert nothing_starts == []


@pytest.mark.parametrize(("argv", "words"), [
    (["eval", "contact", "--gamma", "nan"], "--gamma nan"),
    (["eval", "contact", "--gamma", "1.5"], "--gamma 1.5"),
    (["calibrate-contact", "--within-um", "nan"], "--within-um nan"),
    (["calibrate-contact", "--runs", "0"], "--runs 0"),
    (["calibrate-contact", "--seed", "-3"], "--seed -3"),
    (["calibrate-contact", "--json", "{folder}"], "is a folder"),
    (["calibrate-contact", "--save", "{folder}"], "is a folder"),
    (["train", "puncture", "--data", "{folder}", "--out", "w.pt", "--max-minutes", "nan"], "--max-minutes nan"),
    (["train", "puncture", "--data", "{folder}", "--out", "w.pt", "--threads", "0"], "--threads 0"),
    (["train", "puncture", "--data", "{folder}", "--out", "w.pt", "--aux-weight", "nan"], "--aux-weight"),
    (["train", "puncture", "--data", "{folder}", "--out", "{folder}/x.pt/y.pt", "--json", "j.json"],
     "x.pt is not a folder"),
    (["train", "puncture", "--data", "{folder}", "--out", "w.pt", "--json", "{folder}"], "is a folder"),
    (["watch", "--timeout", "nan"], "--timeout nan"),
    (["watch", "--timeout", "-1"], "--timeout -1"),
    (["dataset", "puncture", "--out", "{folder}/x.pt"], "is not a folder"),
    (["dataset", "puncture", "--out", "{folder}/d", "--seed", "-1"], "--seed -1"),
    (["eval", "puncture", "--gamma", "0.5"], "eval puncture does not use --gamma (used by eval contact)"),
    (["eval", "tip", "--weights", "w.pt"], "eval tip does not use --weights (used by eval puncture)"),
    (["eval", "puncture", "--weights", "{folder}/none.pt"], "none.pt: file not found"),
    (["eval", "puncture", "--speed-mm-s", "nan"], "--speed-mm-s nan"),
    (["run", "{folder}"], "is a folder, not a tree file"),
    (["run", "{folder}/none.yaml"], "none.yaml: no such tree file"),
    (["train", "puncture", "--data", "{folder}", "--out", "w.pt", "--seed", "-1"], "--seed -1"),
    (["calibrate-contact", "{folder}/rec.mcap"], "not a readable JSON recording"),
    (["run", TREE, "--no-record", "--weights", "w.pt"], "runs no puncture detector"),  # it went unused, unsaid
    (["calibrate", "--check", "{folder}/rec.mcap", "--connect", "tcp/127.0.0.1:7999", "--ns", "a b"],
     "--ns: namespace 'a b'"),
], ids=["eval-gamma-nan", "eval-gamma-above-1", "calibrate-contact-within-nan", "calibrate-contact-runs",
        "calibrate-contact-seed", "calibrate-contact-json-folder", "calibrate-contact-save-folder",
        "train-minutes-nan", "train-threads", "train-aux-nan", "train-out-unwritable", "train-json-folder",
        "watch-timeout-nan", "watch-timeout-negative", "dataset-out-file", "dataset-seed", "eval-puncture-gamma",
        "eval-tip-weights", "eval-puncture-weights-missing", "eval-puncture-speed-nan", "run-folder",
        "run-missing-tree", "train-seed-negative", "calibrate-contact-binary-file", "run-weights-unused",
        "calibrate-ns"])
def test_other_commands_refuse_bad_values_before_working(
        argv: list[str], words: str, nothing_starts: list[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x.pt").write_text("a file where a folder is needed")
    (tmp_path / "rec.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)))  # binary: not UTF-8 text
    argv = [a.replace("{folder}", str(tmp_path)) for a in argv]
    err = _refused(argv, capsys)
    assert words in err
    assert nothing_starts == []


def test_bench_mpc_refuses_no_procedures_when_called_directly() -> None:
    with pytest.raises(UsageError, match="procedures"):
        bench_mpc(procedures=0)


def _stat(p99: float | None) -> dict[str, Any]:
    if p99 is None:
        return {"n": 0, "min": None, "median": None, "mean": None, "p95": None, "p99": None, "max": None}
    return {"n": 720, "min": p99 / 4, "median": p99 / 2, "mean": p99 / 2, "p95": p99 * 0.9, "p99": p99, "max": p99}


@pytest.mark.parametrize(("plain", "cnn", "code", "met", "printed"), [
    (3.0, 10.0, 0, True, ["p99 3.0 ms (target <= 5 ms): met", "with CNN p99 10.0 ms (target <= 25 ms): met"]),
    (7.0, 10.0, 0, False, ["p99 7.0 ms (target <= 5 ms): NOT met"]),
    (3.0, 30.0, 0, False, ["with CNN p99 30.0 ms (target <= 25 ms): NOT met"]),
    (3.0, None, 0, True, ["with CNN p99 no samples (target <= 25 ms)"]),
    (None, None, 1, None, ["no frame→command latency was measured"]),
], ids=["both-met", "plain-missed", "cnn-missed", "no-cnn-ticks", "no-samples"])
def test_bench_latency_judges_the_p99_against_the_readme_targets(
        plain: float | None, cnn: float | None, code: int, met: bool | None, printed: list[str], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """A missed target is a measurement (printed, in the JSON, exit 0, as `bench sim`); no samples exits 1."""
    import rvc_bt.bench.latency as latency

    def fake(seed: int, tree: Path, trials: int = 1) -> dict[str, Any]:
        return {"frame_to_command_ms": _stat(plain), "frame_to_command_cnn_ms": _stat(cnn), "trials": trials}

    monkeypatch.setattr(latency, "bench_latency", fake)
    out = tmp_path / "latency.json"
    assert main(["bench", "latency", "--json", str(out)]) == code
    captured = capsys.readouterr()
    for words in printed:
        assert words in captured.out + captured.err
    saved = json.loads(out.read_text())
    assert saved["target_met"] is met
    assert saved["targets"]["frame_to_command_ms"] == {"p99_ms": plain, "target_p99_ms": 5.0,
                                                       "met": None if plain is None else plain <= 5.0}


def test_latency_targets_are_the_readme_p99s_and_inclusive() -> None:
    assert P99_TARGET_MS == {"frame_to_command_ms": 5.0, "frame_to_command_cnn_ms": 25.0}
    verdict = latency_verdict({"frame_to_command_ms": _stat(5.0), "frame_to_command_cnn_ms": _stat(25.0)})
    assert verdict["target_met"] is True and verdict["samples"] == 1440


def test_eval_puncture_uses_the_simulator_named_by_connect(monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    import rvc_bt.evaluation.puncture_eval as puncture_eval

    seen: list[tuple[int, int, tuple[str, ...]]] = []

    def fake(runs: int, seed: int, *_args: Any, connect: tuple[str, ...] = (), **_kwargs: Any) -> dict[str, Any]:
        seen.append((runs, seed, connect))
        return {"runs": runs, "ok": True}

    monkeypatch.setattr(puncture_eval, "evaluate_puncture", fake)
    endpoint = "tcp/127.0.0.1:7999"
    assert main(["eval", "puncture", "--runs", "2", "--seed", "7", "--connect", endpoint]) == 0
    assert seen == [(2, 7, (endpoint,))]
    capsys.readouterr()


def test_a_value_list_starting_with_a_minus_sign_is_read_as_the_flags_value() -> None:
    """`--goal -5,30` reaches the goal check (off the image, once the camera is known), not argparse's
    "expected one argument"; an unknown option is still one."""
    args = build_parser().parse_args(["run", TREE, "--goal", "-5,30", "--motion", "-.5,1"])
    assert (args.goal, args.motion) == ("-5,30", "-.5,1")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", TREE, "--goal", "-x"])


def test_the_simulator_process_names_a_negative_motion_value() -> None:
    """`python -m sim` (what `rvc-bt run` starts) reads "-5,0.3" as --motion's value and refuses it."""
    proc = subprocess.run([sys.executable, "-m", "sim", "--motion", "-5,0.3"], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "python -m sim: error: --motion '-5,0.3': expected amplitude 0..1000 µm" in proc.stderr
    assert "expected one argument" not in proc.stderr
