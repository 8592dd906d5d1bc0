#!/usr/bin/env bash
# `plan serve` against `plan --image` one process a photo (issue 43), in one run on the
# same photos and the same concurrency: throughput and p50/p99 latency of each, and
# their ratios. The photos: the training split of `gen-soles --n 20 --seed 100` (16).
# usage: scripts/bench-serve.sh [REQUESTS (200)] [CONCURRENCY (4)]
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-200}
conc=${2:-4}
cargo build --release --locked -q -p plan -p toolchain
tmp=$(mktemp -d)
trap 'kill "$pid" 2>/dev/null || true; rm -rf "$tmp"' EXIT
target/release/toolchain gen-soles --quiet --n 20 --seed 100 --out "$tmp/d"
target/release/plan serve --listen 127.0.0.1:0 -q 2> "$tmp/serve.log" &
pid=$!
for _ in $(seq 100); do grep -q "listening on" "$tmp/serve.log" && break; sleep 0.1; done
addr=$(sed -n 's/.*http:\/\/\([^ ]*\).*/\1/p' "$tmp/serve.log" | head -1)
python3 - "$addr" "$tmp/d/images/train" "$n" "$conc" <<'PY'
import concurrent.futures as cf, glob, http.client, subprocess, sys, time
addr, photos, n, conc = sys.argv[1], sorted(glob.glob(sys.argv[2] + "/*.png")), int(sys.argv[3]), int(sys.argv[4])
data = [open(p, "rb").read() for p in photos]
host, port = addr.rsplit(":", 1)

def serve(i):
    t = time.perf_counter()
    c = http.client.HTTPConnection(host, int(port), timeout=60)
    c.request("POST", "/plan", body=data[i % len(data)], headers={"Content-Type": "image/png"})
    r = c.getresponse(); r.read(); c.close()
    return time.perf_counter() - t, r.status

def cli(i):
    t = time.perf_counter()
    r = subprocess.run(["target/release/plan", "--image", photos[i % len(photos)], "--out", "/dev/null", "-q"])
    return time.perf_counter() - t, 200 if r.returncode == 0 else r.returncode

def run(f, k):
    t = time.perf_counter()
    with cf.ThreadPoolExecutor(conc) as ex:
        res = list(ex.map(f, range(k)))
    wall = time.perf_counter() - t
    lat = sorted(r[0] * 1e3 for r in res)
    bad = sum(r[1] != 200 for r in res)
    return k / wall, lat[len(lat) // 2], lat[min(len(lat) - 1, int(0.99 * len(lat)))], bad

k_cli = min(n, 60)
rows = [("plan serve", n) + run(serve, n), ("plan --image, a process a photo", k_cli) + run(cli, k_cli)]
print(f"{len(photos)} photos, {conc} at a time")
print("| how | requests | photos/s | p50 ms | p99 ms | failed |")
print("| --- | --- | --- | --- | --- | --- |")
for name, k, thr, p50, p99, bad in rows:
    print(f"| {name} | {k} | {thr:.1f} | {p50:.1f} | {p99:.1f} | {bad} |")
s, c = rows[0], rows[1]
print(f"serve / cli: throughput x{s[2] / c[2]:.2f}, p50 latency x{s[3] / c[3]:.2f}")
PY
