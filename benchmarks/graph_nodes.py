"""What one node of a CUDA graph costs on this GPU: chains of tiny kernels, memsets and
allocations, captured by Warp and replayed.

Usage::

    python benchmarks/graph_nodes.py [--nodes 350] [--worlds 128 2048] [--repeats 20]

A rollout's graph is a chain: each node waits for the one before. Every row replays a
chain of ``--nodes`` nodes of one kind, ``worlds`` threads each where it launches a
kernel, and prints one JSON object with the median replay time (CUDA events) and the time
per node:

* ``kernel``: a kernel whose threads add 1 to their element (the least work a kernel
  node can do);
* ``kernel+memset``: the same kernels, each after a memset of a 4-byte counter (the
  ``nacon`` / ``ncollision`` resets MuJoCo Warp's collision starts with);
* ``kernel+alloc``: the same kernels, each after a ``wp.empty`` of ``worlds`` ints, freed
  at once (inside a capture: a ``MEM_ALLOC`` and a ``MEM_FREE`` node).

The per-node time of ``kernel`` is what merging kernels (or one whole-rollout kernel)
saves at most per node removed; the differences of the other rows are what each memset
and allocation costs. Needs CUDA.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    import warp as wp

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=350, help="kernels per chain")
    ap.add_argument("--worlds", type=int, nargs="+", default=[128, 2048])
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    wp.config.quiet = True
    if not wp.is_cuda_available():
        raise SystemExit("graph_nodes.py needs a CUDA device")
    device = wp.get_device("cuda:0")

    @wp.kernel(enable_backward=False)
    def touch(a: wp.array(dtype=float)):
        i = wp.tid()
        a[i] = a[i] + 1.0

    for W in args.worlds:
        with wp.ScopedDevice(device):
            a = wp.zeros(W, dtype=float)
            counter = wp.zeros(1, dtype=int)
            wp.launch(touch, dim=W, inputs=[a])  # load the module outside the capture
            wp.synchronize_device(device)
            for kind in ("kernel", "kernel+memset", "kernel+alloc"):
                with wp.ScopedCapture(force_module_load=False) as capture:
                    for _ in range(args.nodes):
                        if kind == "kernel+memset":
                            counter.zero_()
                        elif kind == "kernel+alloc":
                            scratch = wp.empty(W, dtype=int)
                            del scratch
                        wp.launch(touch, dim=W, inputs=[a])
                graph = capture.graph
                wp.capture_launch(graph)
                stream = wp.get_stream(device)
                times = []
                for _ in range(args.repeats):
                    e0 = wp.Event(device, enable_timing=True)
                    e1 = wp.Event(device, enable_timing=True)
                    wp.synchronize_device(device)
                    stream.record_event(e0)
                    wp.capture_launch(graph)
                    stream.record_event(e1)
                    wp.synchronize_device(device)
                    times.append(wp.get_event_elapsed_time(e0, e1))
                ms = float(np.median(times))
                print(json.dumps({"kind": kind, "worlds": W, "kernels": args.nodes,
                                  "device": device.name, "replay_ms": round(ms, 4),
                                  "us_per_kernel": round(ms * 1e3 / args.nodes, 3)}),
                      flush=True)


if __name__ == "__main__":
    main()
