"""The GIL is released while the GPU works: other Python threads run meanwhile, several
threads match at once on one matcher (each gets its own result), and Ctrl-C during a long
batch is heard between pairs."""

import os
import signal
import threading
import time

import numpy as np
import pytest

from conftest import features, read_fixture


def test_other_threads_run_while_a_match_runs(disk_matcher):
    f = read_fixture("disk_synth_easy_256")
    data = {"image0": features(f, 0), "image1": features(f, 1)}
    done = threading.Event()
    spins = [0]

    def spin():
        while not done.is_set():
            spins[0] += 1

    t = threading.Thread(target=spin)
    t.start()
    t0 = time.perf_counter()
    disk_matcher(data)
    elapsed = time.perf_counter() - t0
    done.set()
    t.join()
    # Holding the GIL through the call would leave the spinner a few switch intervals.
    rate = spins[0] / elapsed
    print(f"spinner: {spins[0]} turns in {elapsed:.2f} s")
    assert elapsed > 0.05 and rate > 20_000, (spins[0], elapsed)


def test_threads_match_at_once_on_one_matcher(disk_matcher):
    names = ["disk_synth_tiny_32", "disk_synth_easy_256", "disk_synth_tiny_32", "disk_synth_easy_256"]
    fx = [read_fixture(n) for n in names]
    alone = [disk_matcher({"image0": features(f, 0), "image1": features(f, 1)}) for f in fx]
    results = [None] * len(fx)
    errors = []

    def run(i):
        try:
            results[i] = disk_matcher({"image0": features(fx[i], 0), "image1": features(fx[i], 1)})
        except Exception as e:  # reported below
            errors.append(e)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(fx))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    for want, got, f in zip(alone, results, fx):
        np.testing.assert_array_equal(got["matches0"], want["matches0"])
        np.testing.assert_array_equal(got["matches0"][0], f["adaptive.matches0"])
        assert got["stop"] == want["stop"]


def test_ctrl_c_during_a_batch_is_heard_between_pairs(disk_matcher, tiny):
    pairs = [(features(tiny, 0), features(tiny, 1))] * 40
    t0 = time.perf_counter()
    disk_matcher.match_batch(pairs[:2])
    per_pair = (time.perf_counter() - t0) / 2
    timer = threading.Timer(2 * per_pair, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        disk_matcher.match_batch(pairs)
    elapsed = time.perf_counter() - t0
    timer.join()
    print(f"{per_pair:.3f} s a pair; interrupted after {elapsed:.2f} s of {40 * per_pair:.1f}")
    assert elapsed < 20 * per_pair
