"""Issue 13's service check: twin scans that are in the default map, sent back to the
service clean and under light and moderate fog, snow and rain, must come back as their own
top-1 place with `match: true` (standard library and the `itdnet` binary only).

    .venv/bin/python scripts/self_retrieval.py [--models onnx] [--twin out/twin] [--every 5]

Starts `itdnet serve` on a fresh data folder with the map `kitti-07` seeded from the twin
(as `make run` does), degrades every `--every`-th scan of the twin with `itdnet weather`, queries
each with `restore=auto` (or `--restore never`), and prints one line per weather: top-1 is
itself, match: true, both; then the median time of each stage the answers report.
"""

import argparse
import json
import socket
import statistics
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

ITDNET = Path("target/release/itdnet")
WEATHERS = [("clean", None)] + [
    (k, s) for k in ("fog", "snow", "rain") for s in ("light", "moderate")
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def query(base: str, key: str, scan: bytes, restore: str) -> dict:
    request = urllib.request.Request(
        f"{base}/v1/maps/kitti-07/query?k=1&restore={restore}",
        data=scan,
        headers={
            "Authorization": f"Bearer {key}",
            "Content-Type": "application/octet-stream",
        },
    )
    with urllib.request.urlopen(request, timeout=60) as answer:
        return json.load(answer)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--models", default="onnx")
    parser.add_argument(
        "--twin", default="out/twin", help="the twin `make run` seeds kitti-07 from"
    )
    parser.add_argument(
        "--every", type=int, default=5, help="query every N-th scan of the map"
    )
    parser.add_argument("--restore", default="auto", choices=["auto", "never"])
    args = parser.parse_args()
    scans = sorted((Path(args.twin) / "sequences" / "07" / "velodyne").glob("*.bin"))[
        :: args.every
    ]
    if not scans:
        raise SystemExit(f"{args.twin}: no sequences/07 scans (make run renders them)")
    with tempfile.TemporaryDirectory() as data:
        port = free_port()
        base = f"http://127.0.0.1:{port}"
        command = [
            str(ITDNET),
            "serve",
            "--addr",
            f"127.0.0.1:{port}",
            "--data",
            data,
            "--models",
            args.models,
        ]
        server = subprocess.Popen(
            [*command, "--seed-dataset", args.twin, "--seed-seq", "07"]
        )
        try:
            while True:
                try:
                    urllib.request.urlopen(f"{base}/readyz", timeout=5)
                    break
                except OSError:
                    if server.poll() is not None:
                        raise SystemExit("itdnet serve exited") from None
                    time.sleep(1)
            key = subprocess.run(
                [
                    str(ITDNET),
                    "keys",
                    "create",
                    "--data",
                    data,
                    "--name",
                    "self-retrieval",
                    "--scope",
                    "read",
                ],
                check=True,
                capture_output=True,
                text=True,
            ).stdout.strip()
            print("| weather | queries | top-1 is itself | match: true | both |")
            print("|---|---|---|---|---|")
            stages: dict[str, list[float]] = {}
            for kind, severity in WEATHERS:
                itself = matched = both = 0
                for k, scan in enumerate(scans):
                    if kind == "clean":
                        body = scan.read_bytes()
                    else:
                        degraded = Path(data) / "weather.bin"
                        subprocess.run(
                            [
                                str(ITDNET),
                                "weather",
                                str(scan),
                                "--out",
                                str(degraded),
                                "--kind",
                                kind,
                                "--severity",
                                severity,
                                "--seed",
                                str(k),
                            ],
                            check=True,
                            capture_output=True,
                        )
                        body = degraded.read_bytes()
                    answer = query(base, key, body, args.restore)
                    for stage, ms in answer["timings_ms"].items():
                        stages.setdefault(stage, []).append(ms)
                    top = answer["places"][0]["frame_id"] == f"07/{scan.stem}"
                    itself, matched, both = (
                        itself + top,
                        matched + answer["match"],
                        both + (top and answer["match"]),
                    )
                n = len(scans)
                label = kind if severity is None else f"{kind} {severity}"
                print(
                    f"| {label} | {n} | {itself / n:.3f} | {matched / n:.3f} | {both / n:.3f} |",
                    flush=True,
                )
            medians = {k: statistics.median(v) for k, v in sorted(stages.items())}
            print(
                f"\nmap descriptor {answer['descriptor']}; median ms per stage over "
                f"{len(stages['decode'])} queries: "
                + ", ".join(f"{k} {v:.1f}" for k, v in medians.items())
            )
        finally:
            server.terminate()
            server.wait()


if __name__ == "__main__":
    main()
