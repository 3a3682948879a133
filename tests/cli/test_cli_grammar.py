"""One grammar for every ``dpi-testbed`` command: registration, option names and types, the
``--out`` folder, typed one-line errors before any work, and the shared fault options."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import typer

from testbed.cli import COMMANDS, app, main
from testbed.commands.common import OutputFolder
from testbed.trust.faults import Span, faults_from_options


def _click_commands():
    """(command path, click command) of every leaf command and of the swarm group."""
    root = typer.main.get_command(app)
    out = []

    def walk(cmd, path):
        subs = getattr(cmd, "commands", None)
        if path and (not subs or (cmd.callback is not None and any(
                p.name == "out" for p in cmd.params))):
            out.append((path, cmd))
        for name, sub in (subs or {}).items():
            walk(sub, [*path, name])

    walk(root, [])
    return out


COMMAND_PATHS = [" ".join(p) for p, _ in _click_commands()]


def _options(cmd) -> dict[str, object]:
    return {opt: p for p in cmd.params for opt in [*p.opts, *p.secondary_opts]}


def test_importing_the_cli_registers_every_command_without_heavy_imports():
    code = ("import sys, testbed.cli as c, typer; "
            "names = sorted(typer.main.get_command(c.app).commands); "
            "heavy = [m for m in ('torch', 'matplotlib', 'dask', 'detectors', 'scipy', "
            "'testbed.experiments', 'testbed.swarm') if m in sys.modules]; "
            "print(names, heavy)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    names, heavy = done.stdout.strip().split("] [")
    assert names == "[" + ", ".join(repr(n) for n in sorted(n for n, _ in COMMANDS))
    assert heavy == "]", heavy
    assert {"regress", "figures", "swarm", "detector", "keys"} <= {n for n, _ in COMMANDS}


def test_swarm_diagnose_is_a_subcommand_and_its_argparse_main_is_gone():
    import testbed.experiments.swarm_diagnose as diag

    assert "swarm diagnose" in COMMAND_PATHS and "swarm" in COMMAND_PATHS
    assert not hasattr(diag, "main")


@pytest.mark.parametrize("path", COMMAND_PATHS)
def test_help_reads_cleanly_and_has_no_double_negation(path, capsys):
    assert main([*path.split(), "--help"]) == 0
    text = capsys.readouterr().out
    assert "Usage:" in text and "--no-no-" not in text


def test_out_is_always_a_folder_and_sensors_always_sensors():
    for path, cmd in _click_commands():
        opts = _options(cmd)
        assert "--config" not in opts, path
        if "--out" in opts:
            assert opts["--out"].type_descriptor.parameter_info.file_okay is False, path
    assert "--sensors" in _options(dict(_click_commands_by_path())["calibrate-rssi"])


def _click_commands_by_path():
    return [(" ".join(p), c) for p, c in _click_commands()]


def test_trial_and_run_counts_start_at_one(tmp_path, capsys):
    seen = 0
    for path, cmd in _click_commands_by_path():
        for name in ("--trials", "--runs"):
            p = _options(cmd).get(name)
            if p is not None:
                seen += 1
                assert p.min == 1, (path, name)
    assert seen >= 5  # attack, fly, replay --trials; swarm, swarm diagnose --runs
    assert main(["fly", "--trials", "0", "--out", str(tmp_path / "f")]) == 2
    assert "--trials" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()


def test_an_out_path_naming_a_file_is_refused(tmp_path, capsys):
    file = tmp_path / "bench.json"
    file.write_text("{}")
    assert main(["bench", "--out", str(file), "--only", "nothing"]) == 2
    assert "--out" in capsys.readouterr().err


def test_calibrate_rssi_writes_into_the_folder_and_prints_the_paths(tmp_path, capsys):
    out = tmp_path / "cal" / "run"
    assert main(["calibrate-rssi", "--out", str(out), "--seed", "3"]) == 0
    printed = capsys.readouterr().out
    for name in ("rssi_fit.json", "rssi_vs_distance.png"):
        assert (out / name).is_file()
        assert f"wrote {out / name}" in printed


def test_output_folder_removes_only_the_empty_folders_it_created(tmp_path):
    out = tmp_path / "a" / "b" / "c"
    with pytest.raises(RuntimeError), OutputFolder(out):
        out.mkdir(parents=True)
        raise RuntimeError("the run failed")
    assert not (tmp_path / "a").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    with pytest.raises(RuntimeError), OutputFolder(kept / "new"):
        (kept / "new").mkdir()
        (kept / "new" / "partial.bin").write_bytes(b"x")  # a resumable run's partial work
        raise RuntimeError("interrupted")
    assert (kept / "new" / "partial.bin").exists()
    with pytest.raises(RuntimeError), OutputFolder(kept):
        raise RuntimeError("failed before writing")
    assert kept.is_dir()
    lines = []
    with OutputFolder(kept, echo=lines.append):
        (kept / "one.json").write_text("{}")
        (kept / "sub").mkdir()
        (kept / "sub" / "x.csv").write_text("a\n")
    assert lines == [f"wrote {kept / 'one.json'}", f"wrote {kept / 'sub'}/"]


def test_a_failing_replay_leaves_no_empty_out_folder(tmp_path, capsys):
    bad = [tmp_path / "m300.csv", tmp_path / "zf.csv"]
    for p in bad:
        p.write_text("not,a,trajectory\n1,2,3\n")
    out = tmp_path / "runs" / "replay"
    assert main(["replay", "--trajectory", str(bad[0]), "--trajectory", str(bad[1]),
                 "--out", str(out), "--no-rrd", "--workers", "1", "--trials", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dpi-testbed: error:") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()


def test_one_trajectory_file_is_a_clear_error(tmp_path, capsys):
    one = tmp_path / "m300.csv"
    one.write_text("t,x,y,z\n")
    assert main(["replay", "--trajectory", str(one), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert ("--trajectory: give two files, the observer's (M300) then the target's "
            "(ZF-F1200)") in err
    assert "unexpected extra argument" not in err and not (tmp_path / "r").exists()


def test_detector_eval_refuses_bad_weights_before_rendering(tmp_path, capsys):
    csv = tmp_path / "weights.csv"
    csv.write_text("a,b\n1,2\n")
    out = tmp_path / "eval"
    assert main(["detector", "eval", "--weights", str(csv), "--out", str(out),
                 "--frames", "3"]) == 2
    err = capsys.readouterr().err
    assert f"--weights {csv}: not a detector weights file" in err and "IndexError" not in err
    assert not out.exists()  # nothing rendered
    assert main(["detector", "eval", "--weights", str(tmp_path / "missing.pt"), "--out",
                 str(out), "--frames", "3"]) == 2
    assert "file not found" in capsys.readouterr().err


def test_replay_and_swarm_share_the_fault_options():
    cmds = dict(_click_commands_by_path())

    def faults(cmd):
        return {p.name: (p.opts, p.help) for p in cmd.params
                if getattr(p, "rich_help_panel", None) == "Faults"}

    replay, swarm = faults(cmds["replay"]), faults(cmds["swarm"])
    assert replay == swarm
    assert {"packet_loss", "burst_length", "detector_miss", "fault_span", "sensor_dropout",
            "gnss_outage", "gnss_outage_mode", "clock_offset", "manoeuvre"} == set(replay)


def test_fault_targets_default_to_the_commands_d_id_and_unknown_senders_fail():
    zf = "10.0.0.2"
    cfg = faults_from_options(gnss_outages=["1:2", f"{zf}:3:4"], clock_offsets=["0.5"],
                              default_d_id=zf, senders={zf})
    assert cfg.gnss_outages == (Span(1.0, 2.0, zf), Span(3.0, 4.0, zf))
    assert cfg.clock_offsets == ((zf, 0.5),)
    every = faults_from_options(gnss_outages=["1:2"])
    assert every.gnss_outages == (Span(1.0, 2.0, None),)
    from testbed.errors import ConfigError
    with pytest.raises(ConfigError, match=r"--gnss-outage '10\.0\.0\.1:1:2'"):
        faults_from_options(gnss_outages=["10.0.0.1:1:2"], default_d_id=zf, senders={zf})
    with pytest.raises(ConfigError, match="--manoeuvre"):
        faults_from_options(manoeuvres=["10.0.0.9:1:1,0,0"], senders={zf})


def test_replay_refuses_faults_it_cannot_apply(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["replay", "--manoeuvre", "10.0.0.2:1:1,0,0", "--out", str(out)]) == 2
    assert "--manoeuvre: not supported here" in capsys.readouterr().err
    assert main(["replay", "--clock-offset", "10.0.0.1:0.3", "--out", str(out)]) == 2
    assert "sends no beacons here" in capsys.readouterr().err
    assert not out.exists()


def test_swarm_auth_and_keys_scheme_use_the_same_names(tmp_path):
    from testbed.swarm.trust import AUTH
    from testbed.trust.auth import SCHEME_NAMES, SCHEMES, load_keyring

    assert set(SCHEME_NAMES.values()) == set(SCHEMES)
    for name, scheme in SCHEME_NAMES.items():
        assert AUTH[name] == scheme  # swarm --auth NAME signs with the scheme keys --scheme NAME
        out = tmp_path / name
        assert main(["keys", "generate", "--out", str(out), "--vehicles", "10.0.0.1",
                     "--scheme", name, "--seed", "1"]) == 0
        assert load_keyring(out / "keyring.toml").scheme == scheme
    assert main(["keys", "generate", "--out", str(tmp_path / "x"), "--vehicles", "10.0.0.1",
                 "--scheme", "hmac-sha256-128"]) == 2


def test_swarm_without_out_is_a_usage_error(capsys):
    assert main(["swarm", "--runs", "1"]) == 2
    assert "--out" in capsys.readouterr().err


def test_swarm_diagnose_writes_the_breakdown(tmp_path, capsys):
    out = tmp_path / "diag"
    assert main(["swarm", "diagnose", "--uavs", "10", "--max-speed", "20", "--runs", "1",
                 "--duration", "0.5", "--out", str(out)]) == 0
    doc = json.loads((out / "diagnose.json").read_text())
    d = doc["methods"]["dpi"]
    assert sum(d["missed"].values()) == d["ni"] and sum(d["disturbed"].values()) == d["ru"]
    assert f"wrote {out / 'diagnose.json'}" in capsys.readouterr().out
    assert main(["swarm", "diagnose", "--methods", "broadcast", "--out", str(out)]) == 2


def test_a_bad_mapper_option_is_one_line_naming_it(tmp_path, capsys):
    for bad, words in (("foo=1", "'foo=1'"), ("vd_error_tau=abc", "vd_error_tau"),
                       ("vd_error_tau=-1", "vd_error_tau"), ("gnss_bias_model=maybe", "true or")):
        assert main(["replay", "--mapper", bad, "--out", str(tmp_path / "r")]) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, err
        assert not (tmp_path / "r").exists()
