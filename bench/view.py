#!/usr/bin/env python
"""What the live view (hidem.view) costs a run, and how fast it answers.

    .venv/bin/python bench/view.py                 # dense_box(1e5), every 100 steps
    .venv/bin/python bench/view.py --n 20000 --rounds 3 --steps 200   # a quick look

1. overhead: ``dense_box(n)`` run in rounds of ``--steps`` steps, alternately without
   the view (detached) and with it attached every ``--every`` steps and a page
   connected (``hidem.view.probe`` in its own process, as a browser would be: it receives
   and decodes every frame and draws nothing), the same simulation throughout;
   overhead = median(with) / median(without) - 1.
2. roundtrip_ms_1e5: the page clicks "Pause" and waits until the status it receives says
   PAUSED, then "Resume" until it says running (6 clicks) while the run goes on: the time
   from the click sent over the websocket to the page's status showing it (the median).
3. frames_dropped_when_slow: with frames every ``--every`` / 10 steps, a page that
   waits before each websocket read (``--slow`` s, or 3 frame intervals of the fast
   page's stretch if that is longer) against one that reads at once; the run goes on at its speed (rate with the slow page / rate with the fast one is
   printed) and the frames it cannot take are dropped (the view's count) instead of
   queued; true when frames were dropped and the slow page received fewer frames than
   the fast one in the same time.
4. encode_ms_1e6: ``hidem.view.frames.encode_particles`` (positions -> float32, speed
   colours -> uint8, the core's one-pass gather) on 10^6 particles, the median of 21
   (wall) and its CPU time.

The overhead's rounds are also accounted from inside: observer_fraction (the view's time
in the run's thread over the rounds' wall time) and sender_cpu_fraction (the sender
thread's CPU time over it), which the drift of a shared machine does not blur, and
overhead_cpu: the same ratio of the process's CPU time (all its threads: the run, the
sender, the web server), the view's cost when no second core is free for it.

The last line is one JSON object: overhead, overhead_cpu, observer_fraction, sender_cpu_fraction,
encode_ms_1e6, encode_cpu_ms_1e6,
roundtrip_ms_1e5, frames_dropped_when_slow, slow_page_rate_ratio, and the raw rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time

import _common  # noqa: F401  (one core)
import numpy as np

from hidem import scenes
import hidem.view as hv
from hidem.view import frames as fr


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def page(url: str, seconds: float, *extra) -> subprocess.Popen:
    """A probe page in its own process."""
    return subprocess.Popen([sys.executable, "-m", "hidem.view.probe", url, "--seconds",
                             str(seconds), *extra], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.abspath(__file__)))


def encode_bench(n: int = 10**6, repeats: int = 21) -> tuple:
    rng = np.random.default_rng(0)
    pos = rng.random((n, 3))
    vel = rng.standard_normal((n, 3))
    dec = fr.Decimation.make(n, n)
    cl = fr.RadiusClasses.make(np.full(n, 1e-3))
    lut = fr.colour_lut()
    order = fr.frame_order(dec, cl)          # kept by the view per set of particles
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fr.encode_particles(pos, vel, "speed", dec, cl, lut, order=order)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu)), 1e3 * min(wall)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--steps", type=int, default=300, help="steps per round")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of each kind")
    ap.add_argument("--slow", type=float, default=1.0,
                    help="s the slow page waits per read (at least 3 frame intervals)")
    a = ap.parse_args(argv)

    enc, enc_cpu, enc_min = encode_bench()
    print(f"encode 1e6 points: median {enc:.1f} ms wall (fastest {enc_min:.1f} ms), "
          f"{enc_cpu:.1f} ms CPU", flush=True)

    sim = scenes.dense_box(a.n)
    sim.run(steps=a.every, progress=False)          # dt fixed, cards built
    view = hv.serve(sim, every=a.every, port=free_port(), verbose=False)
    fast = page(view.url, 1e6)
    if not view.wait_for_page(60):
        raise SystemExit("the probe page did not connect")
    sim.run(steps=a.every, progress=False)          # the first frame made, sent
    rounds = {"without": [], "with": []}
    cpu_rounds = {"without": [], "with": []}
    obs0, snd0 = view.stats["observer_s"], view.stats["sender_cpu_s"]
    for k in range(2 * a.rounds):
        kind = "with" if k % 2 else "without"
        (view.attach if kind == "with" else view.detach)()
        t, c = time.perf_counter(), time.process_time()
        sim.run(steps=a.steps, progress=False)
        rounds[kind].append(time.perf_counter() - t)
        cpu_rounds[kind].append(time.process_time() - c)
        print(f"  round {k}: {kind:7s} {rounds[kind][-1]:.3f} s", flush=True)
    med = {k: float(np.median(v)) for k, v in rounds.items()}
    overhead = med["with"] / med["without"] - 1.0
    # the process's CPU time (all its threads: the run, the sender, the web server):
    # what the view costs when the machine's other core is not free
    cmed = {k: float(np.median(v)) for k, v in cpu_rounds.items()}
    overhead_cpu = cmed["with"] / cmed["without"] - 1.0
    sent_fast = view.stats["frames_sent"]
    # the view's own time within the "with" rounds: the observer in the run's thread,
    # the sender's CPU (a core the run does not have when the machine is full)
    t_with = sum(rounds["with"])
    observer_fraction = (view.stats["observer_s"] - obs0) / t_with
    sender_fraction = (view.stats["sender_cpu_s"] - snd0) / t_with
    print(f"view's own time in the rounds with it: observer {observer_fraction:.2%} of the "
          f"run's wall time, sender CPU {sender_fraction:.2%}", flush=True)
    print(f"CPU overhead {overhead_cpu:+.2%} (medians {cmed['with']:.3f} s with, "
          f"{cmed['without']:.3f} s without)", flush=True)
    print(f"overhead {overhead:+.2%} (medians {med['with']:.3f} s with, "
          f"{med['without']:.3f} s without; {sent_fast} frames sent)", flush=True)

    # round trip: a page clicks while the run goes on; the run stops when it is done
    view.attach()
    clicker = page(view.url, 0, "--click", "Pause", "--expect", "**PAUSED**",
                   "**running**", "--clicks", "6")

    def stop_when_done():
        clicker.wait()
        view.request("stop")
    th = threading.Thread(target=stop_when_done)
    th.start()
    sim.run(steps=10**9, progress=False)
    th.join()
    trips = json.loads(clicker.stdout.read().splitlines()[-1])["roundtrip_ms"]
    roundtrip = float(np.median(trips)) if trips else float("nan")
    print(f"steering round trip at n = {sim.n}: {[round(x) for x in trips]} ms, median "
          f"{roundtrip:.0f} ms", flush=True)

    view.close()
    fast.terminate()
    fast.wait()

    # a page slower than the run: frames every --every / 10 steps, the fast page for a
    # timed stretch, then a page that waits --slow s before each read for the same time
    view = hv.serve(sim, every=max(1, a.every // 10), port=free_port(), verbose=False)

    def stretch(seconds: float) -> tuple:
        s0, t0 = sim.step, time.perf_counter()
        d0 = view.stats["frames_dropped"]
        while time.perf_counter() - t0 < seconds:
            sim.run(steps=a.every, progress=False)
        return ((sim.step - s0) / (time.perf_counter() - t0),
                view.stats["frames_dropped"] - d0)
    seconds = max(10.0, 4 * med["with"])
    p_fast = page(view.url, seconds + 5)
    view.wait_for_page(30)
    rate_fast, drop_fast = stretch(seconds)
    fast_frames = json.loads(p_fast.communicate()[0].splitlines()[-1])["frames"]
    # slower than the run: at least 3 frame intervals of the fast stretch per read
    slow = max(a.slow, 3.0 * seconds / max(fast_frames, 1))
    p_slow = page(view.url, seconds + 5, "--slow", f"{slow:.3g}")
    time.sleep(2.0)
    rate_slow, drop_slow = stretch(seconds)
    slow_frames = json.loads(p_slow.communicate()[0].splitlines()[-1])["frames"]
    ratio = rate_slow / rate_fast
    dropped_when_slow = bool(drop_slow > 0 and slow_frames < fast_frames)
    print(f"frames every {view.every} steps; fast page: {rate_fast:.1f} steps/s, "
          f"{fast_frames} frames received, {drop_fast} dropped; slow page ({slow:.3g} s per "
          f"read): {rate_slow:.1f} steps/s ({ratio:.2f} of it), {slow_frames} frames "
          f"received, {drop_slow} dropped", flush=True)
    view.close()
    sim.close()
    print("(the machine may be shared: the medians of alternating rounds are the figure)")
    _common.print_json_last({
        "n": a.n, "every": a.every, "overhead": overhead, "overhead_cpu": overhead_cpu,
        "observer_fraction": observer_fraction, "sender_cpu_fraction": sender_fraction,
        "encode_ms_1e6": enc,
        "encode_cpu_ms_1e6": enc_cpu, "encode_fastest_ms_1e6": enc_min,
        "roundtrip_ms_1e5": roundtrip, "roundtrips_ms": trips,
        "frames_dropped_when_slow": dropped_when_slow, "slow_page_rate_ratio": ratio,
        "frames_received_fast": fast_frames, "frames_received_slow": slow_frames,
        "frames_dropped_slow": drop_slow, "slow_page_s_per_read": slow, "rounds_s": rounds,
        "rounds_cpu_s": cpu_rounds,
        "cpus": os.cpu_count()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
