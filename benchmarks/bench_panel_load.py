"""Load on the browser panel while the live loop balances in real time (issue 11).

Starts `nullspace-balance live --no-viewer --panel --port 0 --duration D` in a subprocess, then N
client threads in this process, on loopback only, each sending at most R requests (default 80) as fast as the
server answers (GET /api/state, and every 4th a POST /api/twist of zeros, with the page's Origin
and token); the clients stop by themselves (request budget, or the end of the session). Reports
the session's control steps, overruns (periods longer than Ta) and real-time factor, with and
without the load, and the requests served. Exit status 1 if overruns reach 1 % of the steps.

    python benchmarks/bench_panel_load.py [--clients 50] [--requests 400] [--duration 20]
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

SRC = Path(__file__).resolve().parents[1] / "src"


def _session(duration_s: float) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(SRC), "COLUMNS": "200"}
    cmd = [sys.executable, "-m", "nullspace_balance.cli", "live", "--no-viewer", "--panel"]
    return subprocess.Popen(
        [*cmd, "--port", "0", "--duration", f"{duration_s}"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _summary(stdout: str) -> dict[str, str]:
    rows = {}
    for line in stdout.splitlines():
        cells = line.split("│")
        if len(cells) == 4:
            rows[cells[1].strip()] = cells[2].strip()
    return rows


def _client(
    host: str, port: int, token: str, budget: int, stop: threading.Event, tally: list[int]
) -> None:
    origin = f"http://{host}:{port}"
    post = {"Origin": origin, "Content-Type": "application/json", "X-Panel-Token": token}
    body = json.dumps({"twist": [0, 0, 0, 0, 0, 0]}).encode()
    ok = failed = 0
    for k in range(budget):
        if stop.is_set():
            break
        conn = http.client.HTTPConnection(host, port, timeout=5)
        try:
            if k % 4 == 3:
                conn.request("POST", "/api/twist", body=body, headers=post)
            else:
                conn.request("GET", "/api/state")
            response = conn.getresponse()
            response.read()
            ok += response.status == 200
            failed += response.status != 200
        except ConnectionRefusedError:  # the session has ended
            break
        except OSError:
            failed += 1
        finally:
            conn.close()
    tally.extend([ok, failed])


def run(clients: int, requests: int, duration_s: float) -> dict[str, float]:
    """One session with `clients` x at most `requests` requests (clients = 0: no load)."""
    proc = _session(duration_s)
    assert proc.stdout is not None
    url = proc.stdout.readline().split("control panel: ", 1)[1].strip()
    parts = urlsplit(url)
    token = parse_qs(parts.query)["token"][0]
    host, port = str(parts.hostname), int(parts.port or 80)
    stop = threading.Event()
    tallies: list[list[int]] = [[] for _ in range(clients)]
    threads = [
        threading.Thread(target=_client, args=(host, port, token, requests, stop, tallies[i]))
        for i in range(clients)
    ]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=duration_s + 30.0)
    load_s = time.perf_counter() - t0
    stop.set()
    stdout, stderr = proc.communicate(timeout=duration_s + 60.0)
    if proc.returncode != 0 or "Traceback" in stderr:
        raise RuntimeError(f"live exited {proc.returncode}: {stderr.strip()}")
    rows = _summary(stdout)
    steps = int(rows["control_steps"])
    overruns = int(rows["overruns"])
    served = sum(t[0] for t in tallies if t)
    failed = sum(t[1] for t in tallies if t)
    return {
        "clients": clients,
        "control_steps": steps,
        "overruns": overruns,
        "overrun_percent": 100.0 * overruns / max(steps, 1),
        "real_time_factor": float(rows["real_time_factor"]),
        "requests_ok": served,
        "requests_failed": failed,
        "requests_per_s": served / load_s if clients else 0.0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--requests", type=int, default=80, help="per client, at most")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    args = parser.parse_args()
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    for clients in (0, args.clients):
        r = run(clients, args.requests, args.duration)
        print(
            f"{r['clients']:3d} clients: {r['control_steps']} steps, {r['overruns']} overruns "
            f"({r['overrun_percent']:.2f} %), real-time factor {r['real_time_factor']:.3f}, "
            f"{r['requests_ok']} requests ok ({r['requests_per_s']:.0f}/s), "
            f"{r['requests_failed']} failed"
        )
    sys.exit(0 if r["overrun_percent"] < 1.0 else 1)


if __name__ == "__main__":
    main()
