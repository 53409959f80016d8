"""What can be checked of deploy/ without a container engine: the variable names match
the settings, the commands the files run exist, the health check path is served, and
the service refuses bad settings with a message naming the variable."""
from __future__ import annotations

import configparser
import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from pydantic import ValidationError

from service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
KNOWN = {f"ICEDRIFT_{name.upper()}" for name in Settings.model_fields}
VARIABLE = re.compile(r"ICEDRIFT_[A-Z_]+")
COMPOSE_ONLY = {"ICEDRIFT_INPUTS"}  # docker compose's mount source, not a service setting
#: read by the forecast code itself, in the service's workers and in `icedrift run` alike
#: (forecast.coast.cache: land rasters, coastline geometry, tide tables)
FORECAST_ONLY = {"ICEDRIFT_CACHE_DIR"}
#: the folders icedrift and its libraries write caches to, default under HOME (XDG_CACHE_HOME:
#: pyTMD, imported while the tide tables are not cached, makes its cache folder on import)
CACHE_VARIABLES = ("ICEDRIFT_CACHE_DIR", "XDG_CACHE_HOME", "NUMBA_CACHE_DIR", "MPLCONFIGDIR")


def _deploy_files():
    return sorted(p for p in DEPLOY.rglob("*") if p.is_file())


def test_every_variable_in_deploy_files_is_a_setting():
    for path in _deploy_files():
        used = set(VARIABLE.findall(path.read_text())) - COMPOSE_ONLY - FORECAST_ONLY
        assert used <= KNOWN, f"{path.relative_to(ROOT)} uses unknown {sorted(used - KNOWN)}"


def test_every_setting_documented():
    documented = set(VARIABLE.findall((ROOT / "docs" / "service.md").read_text())) - COMPOSE_ONLY - FORECAST_ONLY
    assert KNOWN <= documented, f"not in docs/service.md: {sorted(KNOWN - documented)}"
    assert documented <= KNOWN, f"docs/service.md names unknown {sorted(documented - KNOWN)}"


def test_settings_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("ICEDRIFT_STATE_DIR", str(tmp_path))
    monkeypatch.setenv("ICEDRIFT_MAX_WORKERS", "3")
    monkeypatch.setenv("ICEDRIFT_API_TOKEN", "")
    settings = Settings()
    assert settings.max_workers == 3 and settings.api_token is None
    assert settings.database_url == f"sqlite:///{tmp_path.resolve() / 'icedrift.db'}"
    monkeypatch.setenv("ICEDRIFT_MAX_WORKERS", "zero")
    with pytest.raises(ValidationError, match="max_workers"):
        Settings()


def test_serve_refuses_missing_data_dir(tmp_path):
    env = {"ICEDRIFT_DATA_DIR": str(tmp_path / "nowhere"), "ICEDRIFT_STATE_DIR": str(tmp_path / "state"),
           "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-m", "service.cli", "serve", "--port", "1"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "ICEDRIFT_DATA_DIR" in done.stderr


def test_serve_refuses_bad_setting_naming_it(tmp_path):
    env = {"ICEDRIFT_DATA_DIR": str(tmp_path), "ICEDRIFT_MAX_WORKERS": "zero", "ICEDRIFT_API_TOKEN": "hush-hush-1",
           "ICEDRIFT_LOG_LEVEL": "LOUD", "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-m", "service.cli", "serve", "--port", "1"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "ICEDRIFT_MAX_WORKERS" in done.stderr and "ICEDRIFT_LOG_LEVEL" in done.stderr
    assert "hush-hush-1" not in done.stderr


@pytest.mark.parametrize("setting, named", [
    ({"ICEDRIFT_DATABASE_URL": "not a url"}, "ICEDRIFT_DATABASE_URL: not a database URL"),
    ({"ICEDRIFT_DATABASE_URL": "sqlite:///{tmp}/no-folder/icedrift.db"}, "ICEDRIFT_DATABASE_URL: cannot open"),
    ({"ICEDRIFT_DATABASE_URL": "postgresql+psycopg://icedrift:hush-hush-2@127.0.0.1:1/icedrift"},
     "ICEDRIFT_DATABASE_URL: cannot"),
    ({"ICEDRIFT_STATE_DIR": "{tmp}/a-file/state"}, "ICEDRIFT_STATE_DIR: cannot create"),
    ({"ICEDRIFT_RUNS_DIR": "{tmp}/a-file/runs"}, "ICEDRIFT_RUNS_DIR: cannot create"),
])
def test_serve_refuses_unusable_state_naming_it(tmp_path, setting, named):
    """A job store or state folder the service cannot open stops it with one line naming the
    variable (it was a traceback from the server's start-up, exit 1 or 3); a password in the
    URL is not shown."""
    (tmp_path / "a-file").write_text("not a folder")
    env = {"ICEDRIFT_DATA_DIR": str(tmp_path), "ICEDRIFT_STATE_DIR": str(tmp_path / "state"), "PATH": "/usr/bin:/bin",
           **{key: value.format(tmp=tmp_path) for key, value in setting.items()}}
    done = subprocess.run([sys.executable, "-m", "service.cli", "serve", "--port", "1"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith(f"icedrift: error: {named}"), done.stderr
    assert "hush-hush-2" not in done.stderr


def _icedrift_help(args: list[str]) -> None:
    """The icedrift subcommand named by ``args`` exists and takes these options."""
    command = args[0]
    done = subprocess.run([sys.executable, "-m", "service.cli", command, "--help"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    for option in (a.split("=")[0] for a in args[1:] if a.startswith("--")):
        assert option in done.stdout, f"icedrift {command} has no option {option}"


def test_dockerfile_entry_command_and_healthcheck():
    text = (DEPLOY / "Dockerfile").read_text()
    assert re.search(r"^USER icedrift", text, re.M), "the image must not run as root"
    entry = re.search(r'^ENTRYPOINT \["(\w+)"\]', text, re.M).group(1)
    cmd = eval(re.search(r"^CMD (\[.*\])", text, re.M).group(1))  # a JSON array of strings
    assert entry == "icedrift"
    _icedrift_help(cmd)
    assert "/healthz" in re.search(r"^HEALTHCHECK.*(?:\n .*)*", text, re.M).group(0)


def _runtime_extras() -> set[str]:
    """The optional-dependency groups the service needs at run time: all but the tests'
    (``distributed``: dask, which runs the ensemble forecasts the service accepts)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return set(project["optional-dependencies"]) - {"test"}


def _installed_extras(pip_line: str) -> set[str]:
    """The extras of the package itself (``.`` or ``.[a,b]``) in a ``pip install`` line."""
    specs = [word for word in shlex.split(pip_line) if word == "." or word.startswith(".[")]
    assert specs, f"no install of the package itself in {pip_line!r}"
    return {extra.strip() for spec in specs for extra in spec[2:-1].split(",") if spec != "."}


def test_compose_takes_the_env_example_settings_from_its_env_file():
    """env.example is to be copied to deploy/.env for docker compose: every ICEDRIFT_*
    setting it gives that the compose file sets in the container must come from that file
    (${NAME:-default}), not a fixed value that ignores it; the container's paths are the
    image's (/data, /state), so the inputs' host folder is the mount's variable, named in
    env.example too."""
    yaml = pytest.importorskip("yaml")  # PyYAML comes with the "distributed" extra
    example = dict(line.split("=", 1) for line in (DEPLOY / "env.example").read_text().splitlines()
                   if line and not line.startswith("#"))
    service = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())["services"]["icedrift"]
    for name, value in service["environment"].items():
        if name in example:
            assert re.fullmatch(rf"\$\{{{name}(:?[-?].*)?\}}", str(value)), \
                f"docker-compose.yml sets {name} to {value!r}, ignoring deploy/.env"
    assert not {"ICEDRIFT_DATA_DIR", "ICEDRIFT_STATE_DIR"} & set(service["environment"])
    mount = re.fullmatch(r"\$\{(\w+):-[^}]*\}:/data:ro", service["volumes"][0])
    assert mount and mount.group(1) in example, service["volumes"][0]


def test_image_copies_what_the_package_build_reads():
    """The Dockerfile copies every file pyproject.toml names (readme, license files) and
    every package folder: a license file left out builds a wheel without it (setuptools
    warns "Pattern 'LICENSE' did not match any files"; a later one refuses)."""
    text = (DEPLOY / "Dockerfile").read_text()
    copied = set()
    for sources in re.findall(r"^COPY (.*) \S+$", text, re.M):
        copied.update(word.rstrip("/") for word in shlex.split(sources) if not word.startswith("--"))
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    project = pyproject["project"]
    packages = {name.rstrip("*") for name in pyproject["tool"]["setuptools"]["packages"]["find"]["include"]}
    needed = {"pyproject.toml", project["readme"], *project["license-files"], *packages}
    assert needed <= copied, f"deploy/Dockerfile does not copy {sorted(needed - copied)}"


def test_the_build_context_keeps_what_the_image_copies():
    """.dockerignore keeps .venv, run folders and the like out of the build context, and
    none of what the Dockerfile copies (a pattern matching one would fail the build)."""
    import fnmatch

    patterns = [line.strip() for line in (ROOT / ".dockerignore").read_text().splitlines()
                if line.strip() and not line.startswith("#")]
    text = (DEPLOY / "Dockerfile").read_text()
    copied = set()
    for sources in re.findall(r"^COPY (.*) \S+$", text, re.M):
        copied.update(word.rstrip("/") for word in shlex.split(sources) if not word.startswith("--"))
    assert copied and not [(c, p) for c in copied for p in patterns if fnmatch.fnmatch(c, p)]
    assert {".venv", "runs", ".git"} <= set(patterns)


def test_image_and_unit_install_the_runtime_extras():
    """The Dockerfile and the systemd unit's install line install dask with icedrift; without
    it every ensemble the service accepts fails when its cluster starts."""
    text = (DEPLOY / "Dockerfile").read_text()
    run = re.search(r"^RUN pip install (.*)$", text, re.M).group(1).split("&&")[0].rstrip("\\ ")
    assert _runtime_extras() <= _installed_extras(run), run
    unit = (DEPLOY / "systemd" / "icedrift.service").read_text()
    line = re.search(r"/opt/icedrift/bin/pip install ([^);\n]*)", unit).group(1)
    assert _runtime_extras() <= _installed_extras(line), line


def test_caches_are_written_where_the_units_and_image_may_write():
    """Each cache folder is set to a writable place: under ReadWritePaths in the systemd
    units (ProtectSystem=strict, ProtectHome=yes leave HOME's ~/.cache read-only) and
    under the /state volume or /tmp in the image (the Kubernetes root file system is
    read-only). ICEDRIFT_CACHE_DIR was not set, so every run rebuilt its land raster and
    tide tables and logged that the cache could not be written."""
    for name in ("icedrift.service", "icedrift-daily.service"):
        unit = configparser.ConfigParser(strict=False, interpolation=None)
        unit.optionxform = str
        unit.read(DEPLOY / "systemd" / name)
        service = unit["Service"]
        writable = service["ReadWritePaths"].split()
        text = (DEPLOY / "systemd" / name).read_text()   # Environment= appears once per variable
        environment = dict(re.findall(r"^Environment=(\w+)=(\S+)$", text, re.M))
        for variable in CACHE_VARIABLES:
            assert variable in environment, f"{name} does not set {variable}"
            assert any(environment[variable].startswith(folder + "/") for folder in writable), \
                f"{name}: {variable}={environment[variable]} is not under ReadWritePaths {writable}"
    text = (DEPLOY / "Dockerfile").read_text()
    environment = dict(re.findall(r"^\s*(?:ENV\s+)?(\w+)=(\S+?)\s*\\?$", text, re.M))
    for variable in CACHE_VARIABLES:
        assert variable in environment, f"deploy/Dockerfile does not set {variable}"
        assert environment[variable].startswith(("/state/", "/tmp/")), f"{variable}={environment[variable]}"


def test_daily_unit_runs_a_forecast_with_an_unreachable_home(tmp_path):
    """The daily unit's environment (its /var/lib/icedrift paths moved under tmp_path) runs
    a one-hour seed forecast with a cold cache and a HOME that cannot be made, as under
    ProtectHome=yes for a system user: without ICEDRIFT_CACHE_DIR and XDG_CACHE_HOME the
    run failed (exit 1, FileNotFoundError from pyTMD making ~/.cache on import)."""
    text = (DEPLOY / "systemd" / "icedrift-daily.service").read_text()
    unit_env = {name: value.replace("/var/lib/icedrift", str(tmp_path / "state"))
                for name, value in re.findall(r"^Environment=(\w+)=(\S+)$", text, re.M)}
    unit_env.pop("NUMBA_CACHE_DIR")   # the kernels' cache stays this machine's (a cold one compiles for minutes)
    env = {k: v for k, v in os.environ.items() if k not in CACHE_VARIABLES}
    env.update(unit_env, HOME="/proc/no-home")   # nothing can be made under /proc, not even by root
    scene = ROOT / "samples" / "liaodong_1999" / "scene.toml"
    done = subprocess.run([sys.executable, "-m", "service.cli", "run", str(scene), "--quiet",
                           "--out", str(tmp_path / "run"), "--set", "duration_hours=1",
                           "--set", "physics.rheology=free-drift", "--set", 'output.products=["report.json"]'],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "run" / "report.json").is_file()
    assert (tmp_path / "state" / "cache" / "tides").is_dir()


def test_systemd_units_run_icedrift():
    for name, command in (("icedrift.service", "serve"), ("icedrift-daily.service", "run")):
        unit = configparser.ConfigParser(strict=False, interpolation=None)
        unit.optionxform = str
        unit.read(DEPLOY / "systemd" / name)
        exec_start = unit["Service"]["ExecStart"].replace("%%", "%")
        words = shlex.split(exec_start)
        if words[:2] == ["/bin/sh", "-c"]:
            words = shlex.split(words[2])
            words = words[1:] if words[0] == "exec" else words
        assert words[0].endswith("/icedrift") and words[1] == command
        _icedrift_help(words[1:])
    timer = configparser.ConfigParser(strict=False, interpolation=None)
    timer.read(DEPLOY / "systemd" / "icedrift-daily.timer")
    assert timer["Timer"]["OnCalendar"].endswith("UTC") and timer["Timer"]["Unit"] == "icedrift-daily.service"


def test_kubernetes_and_compose_files():
    yaml = pytest.importorskip("yaml")  # PyYAML comes with the "distributed" extra
    docs = list(yaml.safe_load_all((DEPLOY / "kubernetes" / "deployment.yaml").read_text()))
    deployment = next(d for d in docs if d["kind"] == "Deployment")
    container = deployment["spec"]["template"]["spec"]["containers"][0]
    _icedrift_help(container["args"])
    assert container["readinessProbe"]["httpGet"]["path"] == "/healthz"
    # /healthz is 503 while the database is down: liveness must not restart the pod for that
    assert "httpGet" not in container["livenessProbe"] and container["livenessProbe"]["tcpSocket"]["port"] == "http"
    assert deployment["spec"]["template"]["spec"]["securityContext"]["runAsNonRoot"] is True
    cron = yaml.safe_load((DEPLOY / "kubernetes" / "cronjob.yaml").read_text())
    assert cron["spec"]["timeZone"] == "Etc/UTC"
    daily = cron["spec"]["jobTemplate"]["spec"]["template"]["spec"]["containers"][0]
    # `icedrift run` reads no ICEDRIFT_* setting: one set here would suggest, wrongly, that
    # the scene's relative paths resolve under ICEDRIFT_DATA_DIR (they resolve against /config)
    assert not [e["name"] for e in daily.get("env", []) if e["name"].startswith("ICEDRIFT_")]
    script = daily["args"][0]
    words = shlex.split(script.replace("$$", "$"))
    _icedrift_help(words[words.index("icedrift") + 1:])
    compose = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())
    postgres = yaml.safe_load((DEPLOY / "docker-compose.postgres.yml").read_text())
    assert set(compose["services"]["icedrift"]["environment"]) <= KNOWN
    url = postgres["services"]["icedrift"]["environment"]["ICEDRIFT_DATABASE_URL"]
    assert url.startswith("postgresql+psycopg://")
