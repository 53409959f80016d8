"""Run ``icedrift serve`` in a subprocess on a free loopback port, for real-HTTP tests
and the service load benchmark (a subprocess, so forecast does not import service)."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

SEED_SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Server:
    def __init__(self, state_dir: Path, data_dir: Path, **env: str):
        self.state_dir, self.data_dir = Path(state_dir), Path(data_dir)
        self.env = {"ICEDRIFT_DATA_DIR": str(data_dir), "ICEDRIFT_STATE_DIR": str(state_dir),
                    "ICEDRIFT_WORKER_POLL_S": "0.2", "ICEDRIFT_HEARTBEAT_S": "0.5", **env}
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = self.state_dir.parent / f"server-{self.port}.log"
        self.process: subprocess.Popen | None = None

    def start(self, timeout_s: float = 30.0) -> "Server":
        env = {k: v for k, v in os.environ.items() if not k.startswith("ICEDRIFT_")}
        env.update(self.env)
        self.log_file = open(self.log_path, "ab")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port)],
            env=env, stdout=self.log_file, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"server did not answer /healthz in {timeout_s} s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log_file.close()

    def kill(self) -> None:
        """SIGKILL: the service gets no chance to clean up (a crash)."""
        self.process.kill()
        self.process.wait()
        self.log_file.close()


FINAL_STATUSES = ("succeeded", "failed", "cancelled")  # a forecast never leaves these


def wait_for(client: httpx.Client, path: str, done, timeout_s: float, interval_s: float = 0.2) -> dict:
    """Poll ``path`` until ``done(body)``; returns the body, or fails with the last one, at
    once when the forecast has reached a final status that is not the awaited one."""
    deadline = time.monotonic() + timeout_s
    body = None
    while time.monotonic() < deadline:
        body = client.get(path).json()
        if done(body):
            return body
        if isinstance(body, dict) and body.get("status") in FINAL_STATUSES:
            raise AssertionError(f"{path} ended {body['status']} without the awaited state; last answer {body}")
        time.sleep(interval_s)
    raise AssertionError(f"{path} not done after {timeout_s} s; last answer {body}")


def sample_scene_json(folder: str = "liaodong_1999") -> dict:
    """The seed sample's scene as the JSON body of ``POST /v1/forecasts``: the TOML start
    time as an RFC 3339 string and its ice and forcing files under ``folder`` of the
    service's data directory (where the caller copies samples/liaodong_1999)."""
    import tomllib

    body = tomllib.loads((SEED_SAMPLE / "scene.toml").read_text())
    body["start"] = body["start"].isoformat().replace("+00:00", "Z")
    body["ice"]["file"] = f"{folder}/{body['ice']['file']}"
    for key, value in body["forcing"].items():
        body["forcing"][key] = f"{folder}/{value}"
    return body
