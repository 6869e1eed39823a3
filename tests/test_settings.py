"""The settings tree: defaults -> robot TOML -> command-line flags -> overrides, each value with its source,
and `milr serve --print-config` / out-of-range flags as a real subprocess."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from hardware.config import DEFAULT_BAUD, MAX_TOML_BYTES, ConfigError, load_config
from server.core.config import CONFIG_BOUNDS, ControllerConfig
from server.settings import SETTING_NAMES, ServerOptions, Settings, format_settings, load_settings

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent


def _toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def _milr_serve(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server.cli", "serve", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)


def test_defaults_when_nothing_is_given() -> None:
    s = load_settings()
    assert s.controller == ControllerConfig() and s.server == ServerOptions()
    assert (s.backend, s.device, s.config_path, s.pacing) == ("emulator", None, None, True)
    assert s.robot.bus.baud == DEFAULT_BAUD
    assert set(s.sources) == set(SETTING_NAMES)
    assert set(s.sources.values()) == {"default"}
    for name in ("controller.rate_hz", "controller.deadman_s", "server.host", "server.port",
                 "server.headless", "bus.baud", "backend", "device"):
        assert name in s.sources


def test_controller_table_values_are_used_with_the_file_as_source(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[controller]\nrate_hz = 50\ndeadman_s = 2\n")
    s = load_settings(config_path=path)
    assert s.controller.rate_hz == 50.0 and s.controller.deadman_s == 2.0
    # TOML integers become the dataclass's floats, so arithmetic downstream never sees an int surprise.
    assert isinstance(s.controller.rate_hz, float)
    assert s.sources["controller.rate_hz"] == f"file {path}"
    assert s.sources["controller.deadman_s"] == f"file {path}"
    assert s.sources["controller.ramp_s"] == "default" and s.controller.ramp_s == ControllerConfig().ramp_s
    assert s.config_path == path and s.sources["config_path"] == "argument"


def test_a_flag_overrides_the_file_and_a_none_flag_does_not(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[controller]\nrate_hz = 50\ndeadman_s = 2\n")
    s = load_settings(flags={"config_path": path, "controller.rate_hz": 75.0, "controller.deadman_s": None,
                             "server.port": None})
    assert s.controller.rate_hz == 75.0 and s.sources["controller.rate_hz"] == "flag --rate"
    assert s.controller.deadman_s == 2.0 and s.sources["controller.deadman_s"] == f"file {path}"
    assert s.server.port == 8000 and s.sources["server.port"] == "default"
    assert s.sources["config_path"] == "flag --config"


def test_server_and_bus_tables_are_honoured_and_baud_flag_overrides(tmp_path: Path) -> None:
    path = _toml(tmp_path, '[server]\nhost = "0.0.0.0"\nport = 9001\nheadless = true\n[bus]\nbaud = 57600\n')
    s = load_settings(config_path=path)
    assert (s.server.host, s.server.port, s.server.headless) == ("0.0.0.0", 9001, True)
    assert s.robot.bus.baud == 57600
    for name in ("server.host", "server.port", "server.headless", "bus.baud"):
        assert s.sources[name] == f"file {path}", name
    assert s.sources["bus.retries"] == "default"

    s = load_settings(config_path=path, flags={"bus.baud": 2_000_000, "server.headless": False,
                                               "server.port": 9100})
    assert s.robot.bus.baud == 2_000_000 and s.sources["bus.baud"] == "flag --baud"
    assert s.server.headless is False and s.sources["server.headless"] == "flag --no-headless"
    assert s.server.port == 9100 and s.sources["server.port"] == "flag --port"
    assert s.server.host == "0.0.0.0"
    # The rest of the robot config survives the baud change.
    assert s.robot.source == path and s.robot.all_ids == load_settings().robot.all_ids


def test_the_scene_frame_rate_comes_from_the_file_or_the_flag(tmp_path: Path) -> None:
    assert load_settings().server.scene_fps == 30.0
    path = _toml(tmp_path, "[server]\nscene_fps = 12\n")
    s = load_settings(config_path=path)
    assert s.server.scene_fps == 12 and s.sources["server.scene_fps"] == f"file {path}"
    s = load_settings(config_path=path, flags={"server.scene_fps": 20.0})
    assert s.server.scene_fps == 20.0 and s.sources["server.scene_fps"] == "flag --scene-fps"


def test_the_scene_shadows_come_from_the_file_or_the_flag(tmp_path: Path) -> None:
    assert load_settings().server.scene_shadows is True
    path = _toml(tmp_path, "[server]\nscene_shadows = false\n")
    s = load_settings(config_path=path)
    assert s.server.scene_shadows is False and s.sources["server.scene_shadows"] == f"file {path}"
    s = load_settings(config_path=path, flags={"server.scene_shadows": True})
    assert s.server.scene_shadows is True and s.sources["server.scene_shadows"] == "flag --scene-shadows"


def test_server_table_may_hold_controller_fields_but_not_the_same_one_twice(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[server]\nramp_s = 0.25\nport = 8123\n")
    s = load_settings(config_path=path)
    assert s.controller.ramp_s == 0.25 and s.sources["controller.ramp_s"] == f"file {path}"
    assert s.server.port == 8123

    path = _toml(tmp_path, "[controller]\nramp_s = 0.25\n[server]\nramp_s = 0.5\n")
    with pytest.raises(ConfigError, match=r"'ramp_s' is set in both \[controller\] and \[server\]"):
        load_settings(config_path=path)


@pytest.mark.parametrize("table", ["controller", "server"])
def test_an_unknown_key_is_refused_naming_it_the_table_and_the_file(tmp_path: Path, table: str) -> None:
    path = _toml(tmp_path, f"[{table}]\nrat_hz = 50\n")
    with pytest.raises(ConfigError) as info:
        load_settings(config_path=path)
    msg = str(info.value)
    assert "'rat_hz'" in msg and f"[{table}]" in msg and str(path) in msg
    assert "rate_hz" in msg  # the known keys are listed
    if table == "server":
        assert "host" in msg and "port" in msg


def test_host_in_controller_table_is_unknown(tmp_path: Path) -> None:
    path = _toml(tmp_path, '[controller]\nhost = "0.0.0.0"\n')
    with pytest.raises(ConfigError, match=r"unknown key 'host' in \[controller\]"):
        load_settings(config_path=path)


@pytest.mark.parametrize(
    ("text", "key", "shown"),
    [
        ('[controller]\nrate_hz = "fast"\n', "rate_hz", "'fast'"),
        ("[controller]\ndeadman_s = true\n", "deadman_s", "True"),
        ('[server]\nport = "8000"\n', "port", "'8000'"),
        ("[server]\nport = 8000.0\n", "port", "8000.0"),
        ("[server]\nheadless = 1\n", "headless", "1"),
        ("[server]\nhost = 5\n", "host", "5"),
        ('[server]\nramp_s = "slow"\n', "ramp_s", "'slow'"),
        ("[server]\nscene_fps = 90\n", "scene_fps", "90"),
        ('[server]\nscene_fps = "30"\n', "scene_fps", "'30'"),
        ('[server]\nscene_shadows = "no"\n', "scene_shadows", "'no'"),
    ],
)
def test_a_wrong_typed_value_is_refused_naming_key_and_value(
    tmp_path: Path, text: str, key: str, shown: str
) -> None:
    path = _toml(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_settings(config_path=path)
    msg = str(info.value)
    assert key in msg and shown in msg and str(path) in msg


def test_an_out_of_range_file_value_is_refused_even_when_a_flag_overrides_it(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[controller]\nrate_hz = 5000\n")
    refused = r"\[controller\] rate_hz must be in \[1, 500\] Hz \(.*\), got 5000"
    with pytest.raises(ConfigError, match=refused) as info:
        load_settings(config_path=path, flags={"controller.rate_hz": 50.0})
    assert str(path) in str(info.value)


def test_bad_flag_and_override_values_name_their_layer() -> None:
    with pytest.raises(ValueError, match=r"flag --rate: rate_hz must be in \[1, 500\] Hz \(.*\), got 0"):
        load_settings(flags={"controller.rate_hz": 0.0})
    with pytest.raises(ValueError, match=r"flag --baud: bus\.baud: 12345 is not a Dynamixel rate"):
        load_settings(flags={"bus.baud": 12345})
    margin = r"override controller\.speed_margin: speed_margin must be in \(0, 1\]"
    with pytest.raises(ValueError, match=margin):
        load_settings(overrides={"speed_margin": 2.0})
    with pytest.raises(ValueError, match=r"override server\.port: port must be an integer in 1\.\.65535"):
        load_settings(overrides={"server.port": True})


def test_unknown_flag_and_override_names_are_refused() -> None:
    with pytest.raises(ValueError, match=r"'controller\.ramp_s'"):
        load_settings(flags={"controller.ramp_s": 0.3})  # no command-line flag sets it
    with pytest.raises(ValueError, match="'token'"):
        load_settings(overrides={"token": "x"})
    with pytest.raises(ValueError, match="given twice"):
        load_settings(overrides={"ramp_s": 0.3, "controller.ramp_s": 0.4})
    with pytest.raises(ValueError, match="both as an argument and as the --config flag"):
        load_settings(config_path=Path("a.toml"), flags={"config_path": Path("b.toml")})


def test_overrides_accept_bare_controller_names_and_come_after_flags(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[controller]\nramp_s = 2.0\nrate_hz = 50\n")
    overrides = {"speed_margin": 1.0, "ramp_s": 0.3, "controller.rate_hz": 80, "pacing": False}
    s = load_settings(config_path=path, flags={"controller.rate_hz": 60.0}, overrides=overrides)
    assert s.controller.speed_margin == 1.0 and s.controller.ramp_s == 0.3 and s.controller.rate_hz == 80.0
    assert s.pacing is False
    for name in ("controller.speed_margin", "controller.ramp_s", "controller.rate_hz", "pacing"):
        assert s.sources[name] == "override", name


def test_the_dynamixel_backend_needs_a_device() -> None:
    with pytest.raises(ValueError, match="device"):
        load_settings(flags={"backend": "dynamixel"})
    s = load_settings(flags={"backend": "dynamixel", "device": "/dev/ttyUSB0"})
    assert (s.backend, s.device) == ("dynamixel", "/dev/ttyUSB0")
    assert s.sources["backend"] == "flag --backend" and s.sources["device"] == "flag --device"
    with pytest.raises(ValueError,
                       match="backend must be one of emulator, dynamixel, sim, fake, got 'mujoco'"):
        Settings(backend="mujoco")  # type: ignore[arg-type]


def test_format_settings_lists_every_setting_with_value_and_source(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[controller]\nrate_hz = 50\n[bus]\nbaud = 2000000\n")
    s = load_settings(config_path=path, flags={"server.port": 8123})
    lines = format_settings(s).splitlines()
    rows = {line.split()[0]: line.split(maxsplit=2)[1:] for line in lines[1:]}
    assert list(rows) == list(SETTING_NAMES)
    assert rows["controller.rate_hz"] == ["50", f"file {path}"]
    assert rows["bus.baud"] == ["2000000", f"file {path}"]
    assert rows["server.port"] == ["8123", "flag --port"]
    assert rows["controller.deadman_s"] == ["0.5", "default"]
    assert rows["device"] == ["(none)", "default"]
    assert rows["config_path"] == [str(path), "argument"]


def test_print_config_reports_a_missing_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    text = format_settings(load_settings(config_path=missing))
    assert re.search(rf"^config_path\s+{re.escape(str(missing))} \(not found: robot defaults\)\s+argument$",
                     text, re.MULTILINE)


def test_milr_serve_print_config_shows_effective_values_and_sources(tmp_path: Path) -> None:
    path = _toml(tmp_path, '[controller]\nrate_hz = 50\ndeadman_s = 2\n[server]\nport = 9002\n')
    proc = _milr_serve("--print-config", "--config", str(path), "--rate", "75", "--no-scene-shadows")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    src = re.escape(f"file {path}")
    assert re.search(r"^controller\.rate_hz\s+75\s+flag --rate$", out, re.MULTILINE), out
    assert re.search(r"^server\.scene_shadows\s+false\s+flag --no-scene-shadows$", out, re.MULTILINE), out
    assert re.search(rf"^controller\.deadman_s\s+2\s+{src}$", out, re.MULTILINE), out
    assert re.search(rf"^server\.port\s+9002\s+{src}$", out, re.MULTILINE), out
    assert re.search(r"^server\.host\s+127\.0\.0\.1\s+default$", out, re.MULTILINE), out
    assert re.search(r"^bus\.baud\s+1000000\s+default$", out, re.MULTILINE), out
    assert "milr: open" not in out  # nothing was served


@pytest.mark.parametrize(
    ("args", "flag", "bound", "value"),
    [
        (("--port", "70000"), "--port", "1..65535", "70000"),
        (("--rate", "0"), "--rate", "rate_hz must be in [1, 500] Hz", "got 0"),
        (("--rate", "501"), "--rate", "rate_hz must be in [1, 500] Hz", "got 501"),
        (("--rate", "nan"), "--rate", "rate_hz must be a finite number", "nan"),
        (("--deadman-s", "-1"), "--deadman-s", "deadman_s must be 0 (off) or in [0.05, 60] s", "got -1"),
        (("--deadman-s", "0.01"), "--deadman-s", "deadman_s must be 0 (off) or in [0.05, 60] s", "got 0.01"),
        (("--deadman-s", "61"), "--deadman-s", "deadman_s must be 0 (off) or in [0.05, 60] s", "got 61"),
        (("--deadman-s", "inf"), "--deadman-s", "finite", "inf"),
        (("--baud", "12345"), "--baud", "1000000", "12345"),
        (("--scene-fps", "0.5"), "--scene-fps", "1..60", "0.5"),
        (("--scene-fps", "nan"), "--scene-fps", "1..60", "nan"),
    ],
)
def test_out_of_range_flags_exit_2_naming_flag_bound_and_value(
    args: tuple[str, str], flag: str, bound: str, value: str
) -> None:
    proc = _milr_serve("--print-config", *args)
    assert proc.returncode == 2
    assert f"argument {flag}:" in proc.stderr and bound in proc.stderr and value in proc.stderr, proc.stderr
    assert proc.stdout == ""


def test_a_bad_toml_exits_2_with_a_one_line_message(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[controller]\nrat_hz = 50\n")
    proc = _milr_serve("--print-config", "--config", str(path))
    assert proc.returncode == 2
    assert proc.stderr.startswith("milr serve: ") and "'rat_hz'" in proc.stderr and str(path) in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_allowed_origins_come_from_the_server_table_and_must_be_origins(tmp_path: Path) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text('[server]\nallowed_origins = ["https://robot.lab", "http://10.0.0.5:8000"]\n')
    s = load_settings(config_path=cfg)
    assert s.server.allowed_origins == ("https://robot.lab", "http://10.0.0.5:8000")
    assert s.sources["server.allowed_origins"] == f"file {cfg}"
    assert "https://robot.lab, http://10.0.0.5:8000" in format_settings(s)
    assert load_settings().server.allowed_origins == ()
    for bad in ('"https://robot.lab"', '["robot.lab"]', '["https://robot.lab/path"]', '[1]', '["http://a:99999"]'):
        cfg.write_text(f"[server]\nallowed_origins = {bad}\n")
        with pytest.raises(ConfigError, match="allowed_origins"):
            load_settings(config_path=cfg)


# ---------------------------------------------------------------- every numeric setting has a bound

def _just_outside(name: str) -> list[float]:
    b = CONFIG_BOUNDS[name]
    step = 1e-6 * max(1.0, abs(b.hi))
    low = [b.lo] if b.lo_open else [b.lo - step]
    if b.off is not None and b.off in low:
        low = []
    return [*low, b.hi + step, 1e12, -1e12]


@pytest.mark.parametrize("name", sorted(CONFIG_BOUNDS))
def test_every_bound_holds_alike_in_the_file_and_as_an_override_naming_the_bound_and_the_value(
        tmp_path: Path, name: str) -> None:
    b = CONFIG_BOUNDS[name]
    for value in (b.lo if not b.lo_open else b.lo + 1e-6, b.hi):
        path = _toml(tmp_path, f"[controller]\n{name} = {value!r}\n")
        assert getattr(load_settings(config_path=path).controller, name) == pytest.approx(value)
    rng = f"{'(' if b.lo_open else '['}{b.lo:g}, {b.hi:g}]"
    for value in _just_outside(name):
        expected = f"{name} must be {'0 (off) or ' if b.off is not None else ''}in {rng}"
        path = _toml(tmp_path, f"[controller]\n{name} = {value!r}\n")
        with pytest.raises(ConfigError) as from_file:
            load_settings(config_path=path)
        with pytest.raises(ValueError) as from_override:
            load_settings(overrides={name: value})
        # One check, one message, whichever layer brought the value in; it ends with the bound's reason.
        tail = f"{expected}{' ' + b.unit if b.unit else ''} ({b.why}), got {value:g}"
        assert str(from_file.value) == f"{path}: [controller] {tail}"
        assert str(from_override.value) == f"override controller.{name}: {tail}"


def test_the_deadman_takes_0_for_off_and_nothing_between_0_and_its_floor() -> None:
    assert load_settings(flags={"controller.deadman_s": 0.0}).controller.deadman_s == 0.0
    assert load_settings(flags={"controller.deadman_s": 0.05}).controller.deadman_s == 0.05
    refused = r"^flag --deadman-s: deadman_s must be 0 \(off\) or in \[0\.05, 60\] s"
    with pytest.raises(ValueError, match=refused):
        load_settings(flags={"controller.deadman_s": 0.001})


def test_a_flag_is_refused_by_the_same_check_as_the_file(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[controller]\nrate_hz = 600\n")
    with pytest.raises(ConfigError) as from_file:
        load_settings(config_path=path)
    proc = _milr_serve("--print-config", "--rate", "600")
    assert proc.returncode == 2
    message = str(from_file.value).split("] ", 1)[1]  # after "<path>: [controller] "
    assert f"argument --rate: {message}" in proc.stderr, (message, proc.stderr)


# ---------------------------------------------------------------- every TOML is read with a size bound

def _big(path: Path, size: int) -> Path:
    # Valid TOML of the given size (a comment), so only the bound can refuse it.
    path.write_bytes(b"#" + b"x" * (size - 2) + b"\n")
    return path


def test_a_robot_config_over_the_size_bound_is_refused_before_it_is_parsed(tmp_path: Path) -> None:
    size = MAX_TOML_BYTES + 1
    path = _big(tmp_path / "robot.toml", size)
    expected = f"{path}: the file is {size} bytes, over the {MAX_TOML_BYTES}-byte bound of a TOML file"
    with pytest.raises(ConfigError) as info:
        load_settings(config_path=path)
    assert str(info.value) == expected
    with pytest.raises(ConfigError) as info:
        load_config(path)  # the hardware layer's own reader (milr emulate, milr calibrate)
    assert str(info.value) == expected
    proc = _milr_serve("--print-config", "--config", str(path))
    assert proc.returncode == 2 and proc.stderr.strip() == f"milr serve: {expected}", proc.stderr
    _big(path, MAX_TOML_BYTES)  # at the bound: read and parsed
    assert load_settings(config_path=path).config_path == path


def test_a_trial_script_and_a_sweep_grid_over_the_size_bound_are_refused(tmp_path: Path) -> None:
    from server.trials.script import ScriptError, load_script
    from server.trials.sweep import GridError, load_grid

    size = MAX_TOML_BYTES + 10
    script = _big(tmp_path / "trial.toml", size)
    with pytest.raises(ScriptError) as info:
        load_script(script)
    assert str(script) in str(info.value) and f"{size} bytes" in str(info.value)
    assert f"{MAX_TOML_BYTES}-byte bound" in str(info.value)
    grid = _big(tmp_path / "grid.toml", size)
    with pytest.raises(GridError) as grid_info:
        load_grid(grid)
    assert str(grid) in str(grid_info.value) and f"{size} bytes" in str(grid_info.value)
    assert f"{MAX_TOML_BYTES}-byte bound" in str(grid_info.value)


def test_a_config_that_is_not_a_regular_file_is_refused_without_waiting(tmp_path: Path) -> None:
    fifo = tmp_path / "robot.toml"
    os.mkfifo(fifo)  # nobody writes: a plain open() would wait for a writer for ever
    out: list[BaseException | None] = []

    def load() -> None:
        try:
            load_settings(config_path=fifo)
            out.append(None)
        except BaseException as exc:
            out.append(exc)

    thread = threading.Thread(target=load, daemon=True)
    thread.start()
    thread.join(timeout=10.0)
    assert not thread.is_alive(), "reading the config blocked on a FIFO"
    assert isinstance(out[0], ConfigError) and str(out[0]) == (
        f"{fifo}: cannot read the config: {fifo} is not a regular file")
    with pytest.raises(ConfigError, match="is not a regular file"):
        load_settings(config_path=Path("/dev/zero"))  # endless: the bound alone would also stop it
