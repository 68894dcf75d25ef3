"""A family of Push-T-like models of growing size, to measure where the fused kernels stop
paying (the crossover that ``riskdr_backends.warp_auto.AUTO_FUSED_MAX_NV`` sets).

Each member is an ``mjcf`` task (a model file and a run file, no Python): a box on the
floor that slides and turns in the plane (3 dofs), a pusher that slides in x and y (2
dofs, velocity servos) and, hanging off the pusher, a planar chain of ``m`` hinged links
(motors) that sweep against the box; ``nv = 5 + m``. Contacts are the declared pairs only:
box-floor (the box sits 1 mm into the floor, as Push-T's T rests on it: 16 rows), pusher-box
and each link-box (a few rows more where they touch). Every fused kernel of the ``warp``
backend covers every member.

    python benchmarks/nv_family.py results/nv_family                 # writes nvN/ folders
    python benchmarks/nv_family.py results/nv_family --nv 5 9 15
    for f in results/nv_family/nv*/run.toml; do
      for on in true false; do
        riskdr bench --config $f --backend warp -R 16 --json --in-process \\
          --option warp.fused_position=$on --option warp.fused_velocity=$on \\
          --option warp.fused_tail=$on --option warp.fused_contact=$on
      done
    done > bench.jsonl
    python benchmarks/nv_family.py --summarize bench.jsonl           # the crossover

(``benchmarks/gpu_figures.sh crossover`` runs all of it.) The summary pairs each member's
rows with and without the fused stages (the fused solver is on in both) and names the
largest ``nv`` at which the fused stages are faster.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_NV = (5, 7, 9, 11, 13, 15)
FUSED_STAGES = ("fused_position", "fused_velocity", "fused_tail", "fused_contact")

_LINK = 0.04  # link length [m]


def model_xml(nv: int) -> str:
    """The MJCF of the member with ``nv`` dofs (``nv >= 5``)."""
    if nv < 5:
        raise ValueError(f"nv must be >= 5 (box 3 + pusher 2), got {nv}")
    m = nv - 5
    chain, close = [], []
    for i in range(m):
        pos = "0 0 0" if i == 0 else f"0 {_LINK} 0"
        chain.append(f'<body name="link{i}" pos="{pos}">'
                     f'<joint name="j{i}" type="hinge" axis="0 0 1" damping="0.002"/>'
                     f'<geom name="link{i}" type="capsule" fromto="0 0 0 0 {_LINK} 0" '
                     f'size="0.008" mass="0.02"/>')
        close.append("</body>")
    pairs = ['<pair geom1="box" geom2="floor"/>', '<pair geom1="pusher" geom2="box"/>']
    pairs += [f'<pair geom1="link{i}" geom2="box"/>' for i in range(m)]
    motors = [f'<motor name="m{i}" joint="j{i}" ctrlrange="-0.05 0.05"/>' for i in range(m)]
    return f"""<mujoco model="nv{nv}">
  <!-- benchmarks/nv_family.py: box (3 dofs) + pusher (2) + {m} hinged links; nv = {nv} -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="implicitfast" solver="Newton" cone="pyramidal"
          iterations="4" ls_iterations="8"/>
  <default><geom contype="0" conaffinity="0" friction="0.5 0.005 0.0001"/></default>
  <worldbody>
    <light name="sun" pos="0 0 1" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="0 0 0.8" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" size="1 1 0.05"/>
    <body name="box" pos="0.1 0 0.049">
      <joint name="box_x" type="slide" axis="1 0 0"/>
      <joint name="box_y" type="slide" axis="0 1 0"/>
      <joint name="box_yaw" type="hinge" axis="0 0 1"/>
      <geom name="box" type="box" size="0.05 0.05 0.05" mass="0.5"/>
    </body>
    <body name="pusher" pos="-0.05 -0.1 0.049">
      <joint name="pusher_x" type="slide" axis="1 0 0"/>
      <joint name="pusher_y" type="slide" axis="0 1 0"/>
      <geom name="pusher" type="sphere" size="0.015" mass="0.1"/>
      {"".join(chain)}{"".join(close)}
    </body>
  </worldbody>
  <contact>
    {" ".join(pairs)}
  </contact>
  <actuator>
    <velocity name="vx" joint="pusher_x" kv="10" ctrlrange="-0.5 0.5"/>
    <velocity name="vy" joint="pusher_y" kv="10" ctrlrange="-0.5 0.5"/>
    {" ".join(motors)}
  </actuator>
</mujoco>
"""


RUN_TOML = """# benchmarks/nv_family.py: the nv = {nv} member as an `mjcf` task
#   riskdr bench --config {folder}/run.toml --backend warp -R 16
seed = 1

[task]
name = "mjcf"

[task.config]
model = "model.xml"
camera = "top"

[task.config.cost.position]
kind = "position"
body = "box"
target = [0.25, 0.0, 0.05]
dims = [0, 1]
weight = 10.0
error = {{ name = "position", unit = "m", goal = 0.02 }}

[task.config.cost.reach]
kind = "distance"
bodies = ["pusher", "box"]
weight = 1.0
terminal = false

[task.config.cost.effort]
kind = "effort"
weight = 0.01
"""


def write(out: Path, nvs: tuple[int, ...] = DEFAULT_NV) -> list[Path]:
    """Write ``out/nvNN/model.xml`` and ``run.toml`` per member (``NN`` the zero-padded nv,
    so that a glob lists them smallest first); their run files."""
    runs = []
    for nv in nvs:
        folder = out / f"nv{nv:02d}"  # nv05, ...: the crossover job runs them in order
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "model.xml").write_text(model_xml(nv))
        (folder / "run.toml").write_text(RUN_TOML.format(nv=nv, folder=folder))
        runs.append(folder / "run.toml")
    return runs


def _fused(row: dict) -> bool | None:
    """Whether a bench row ran with the fused stages forced on (True), off (False), or
    neither (None: not a row of this family's runs)."""
    given = [row.get("backend_config", {}).get(k) for k in FUSED_STAGES]
    if all(v is True for v in given):
        return True
    if all(v is False for v in given):
        return False
    return None


def summarize(rows: list[dict]) -> dict:
    """Per ``(nv, R)``: the median replan with and without the fused stages and their
    ratio; ``crossover``: the largest nv whose fused replan is faster at every R measured
    for it, below the smallest nv where it is not (None where no member was faster)."""
    table: dict[tuple[int, int], dict] = {}
    for row in rows:
        fused = _fused(row)
        if fused is None or row.get("replan_ms_median") is None:
            continue
        nv = int(Path(row["task_config"]["model"]).parent.name.removeprefix("nv"))
        cell = table.setdefault((nv, int(row["domains"])), {})
        cell["fused_ms" if fused else "unfused_ms"] = row["replan_ms_median"]
    out = []
    for (nv, r), cell in sorted(table.items()):
        if {"fused_ms", "unfused_ms"} <= set(cell):
            out.append({"nv": nv, "domains": r, **cell,
                        "ratio": cell["fused_ms"] / cell["unfused_ms"]})
    slower = sorted({c["nv"] for c in out if c["ratio"] >= 1.0})
    faster = sorted({c["nv"] for c in out if c["ratio"] < 1.0
                     and (not slower or c["nv"] < slower[0])})
    return {"rows": out, "crossover": faster[-1] if faster else None,
            "first_slower": slower[0] if slower else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", nargs="?", type=Path, help="folder to write the members into")
    ap.add_argument("--nv", type=int, nargs="+", default=list(DEFAULT_NV))
    ap.add_argument("--summarize", type=Path, metavar="BENCH_JSONL",
                    help="riskdr bench --json rows of the members: print the crossover")
    args = ap.parse_args(argv)
    if args.summarize is not None:
        rows = [json.loads(line) for line in args.summarize.read_text().splitlines()
                if line.startswith("{")]
        s = summarize(rows)
        print("| nv | R | fused ms | MuJoCo Warp's ms | fused / MuJoCo Warp's |")
        print("|---|---|---|---|---|")
        for c in s["rows"]:
            print(f"| {c['nv']} | {c['domains']} | {c['fused_ms']:.2f} | "
                  f"{c['unfused_ms']:.2f} | {c['ratio']:.3f} |")
        print(f"crossover: fused faster up to nv = {s['crossover']}; first slower at "
              f"nv = {s['first_slower']}")
        return 0
    if args.out is None:
        ap.error("give OUT (a folder to write the members into) or --summarize FILE")
    for run in write(args.out, tuple(args.nv)):
        print(run)
    return 0


if __name__ == "__main__":
    sys.exit(main())
