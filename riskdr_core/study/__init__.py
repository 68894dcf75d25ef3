"""Studies: a grid of run configs × S seeds, resumable, into one results directory.

``run_study(config, out_dir)`` expands the grid (:mod:`riskdr_core.experiment.grid`), sorts
the cells into *compile groups* (cells that share one compiled episode,
:func:`riskdr_core.experiment.build.static_key`: same static sizes, any risk operator via
the planner's risk bank, any float options of the algorithm / task), compiles one episode
per group and
runs each cell's seeds in one ``vmap``-ed call, cell after cell. Each finished cell is
committed at once, atomically::

    RESULTS/
      study.json          resolved study config, the expanded cells, groups and risk banks,
                          each cell's task provenance (e.g. its model file and sha256)
      environment.json    versions, devices, git revision
      cells/<id>.npz      per-step curves of a cell (cost, each declared error)
      cells/<id>.json     the cell's resolved config, hash, seeds, per-trial metrics and
                          timing; written last (write-then-rename): a cell counts as finished
                          only when this file exists and matches its .npz (sha256)
      trials.csv          one row per cell × seed (plus trials.parquet if pyarrow is present)
      curves.npz          per-step curves of every cell: "<id>/time", "<id>/<name>_error"...
      paired.csv          each cell against its reference cell (paired per-seed differences)
      summary.md          mean ± SE per cell, then the paired differences
      fig2a_cost.png/pdf, fig2b_<name>_error.png/pdf, cost_vs_<param>.png/pdf

The metrics, curves and figures follow the errors the task declares
(:class:`~riskdr_core.ErrorSpec`): ``final_<name>_error`` in ``trials.csv``, the curve
``<name>_error``, the figure ``fig2b_<name>_error``; a task that keeps its error names
keeps the file names and columns of riskdr 0.2.

Re-running the same command resumes: finished cells whose config hash and seeds match are
skipped; a cell file made with other seeds or another config is never mixed in (it is
recomputed, with a note). Finished cells whose task was built from something else than
now (its ``Task.provenance``: a model file edited in between) are refused, in one line
(:mod:`riskdr_core.study.provenance`). ``force=True`` recomputes every cell. A killed run
(SIGINT, SIGKILL) loses at most the cell in progress.

Timing: ``planning_ms`` is the wall time of a cell's run divided by its number of replans,
with the ``S`` seeds batched in one call (it includes the execution steps on the true model
and excludes compilation); ``planning_ms_per_seed`` divides it by ``S`` further. Jittable
backends compile ahead of time; a host backend (``mujoco``) JIT-compiles its planner
functions during the first call of a compile group, so that cell's time includes it: its
``timing`` says ``includes_jit: true`` and ``summary.md`` marks it with †.

Ownership: a results directory belongs to one study (``study.json``); another study there
is refused unless ``force=True``, and a running study holds an exclusive lock on it
(:mod:`riskdr_core.study.owner`). A damaged ``study.json`` is named and rebuilt by a rerun
of its study, which resumes from the intact cell files. Every output is written with
write-then-rename; output paths are checked before anything runs. JSON files are strict:
non-finite numbers are ``null``. A cell file without its ``record_sha256`` is not finished.

Devices: with several local devices (GPUs, or CPU devices from
``XLA_FLAGS=--xla_force_host_platform_device_count=2``, about 2x faster on a 2-core CPU) the
seeds of each call are split over them. Results then agree with a one-device run only to
float round-off (XLA compiles the partitioned program differently), so each cell records
its devices in ``timing``.

The package holds one concept per module:

* :mod:`riskdr_core.study.groups`: compile groups and the runner of a group's episode;
* :mod:`riskdr_core.study.run`: :func:`run_study`, the resumable loop over the groups;
* :mod:`riskdr_core.study.provenance`: the cells' task provenance, recorded and checked;
* :mod:`riskdr_core.study.tables`: :class:`StudyResults` and the pure tables on it
  (:func:`summarize`, the metric columns);
* :mod:`riskdr_core.study.store`: cell files, atomic commits, resume checks;
* :mod:`riskdr_core.study.record`: ``study.json`` read back (or why it is damaged) and
  :func:`load_results`;
* :mod:`riskdr_core.study.owner`: the results directory's owner and lock;
* :mod:`riskdr_core.study.stats`: statistics as pure NumPy functions;
* :mod:`riskdr_core.study.paired`: the reference rule and paired comparisons;
* :mod:`riskdr_core.study.figures`: the figures;
* :mod:`riskdr_core.study.summary`: writes ``summary.md``, ``trials.csv`` and the other
  output files.

Imports point one way: stats and tables, then store, paired and figures, then summary,
then run.
"""

from riskdr_core.experiment.grid import Cell, StudyConfig, load_preset, load_study
from riskdr_core.study.figures import default_figure_domains, make_figures
from riskdr_core.study.groups import (
    Group,
    GroupRunner,
    cell_planner_params,
    clear_compiled,
    group_cells,
)
from riskdr_core.study.record import load_results
from riskdr_core.study.run import run_study, study_record
from riskdr_core.study.store import (
    CELL_FORMAT,
    STUDY_FORMAT,
    cell_errors,
    code_version,
    read_cell,
    write_cell,
)
from riskdr_core.study.summary import summary_markdown, trials_csv, write_outputs
from riskdr_core.study.tables import StudyResults, metric_columns, summarize

__all__ = [
    "CELL_FORMAT",
    "STUDY_FORMAT",
    "Cell",
    "Group",
    "GroupRunner",
    "StudyConfig",
    "StudyResults",
    "cell_errors",
    "cell_planner_params",
    "clear_compiled",
    "code_version",
    "default_figure_domains",
    "group_cells",
    "load_preset",
    "load_results",
    "load_study",
    "make_figures",
    "metric_columns",
    "read_cell",
    "run_study",
    "study_record",
    "summarize",
    "summary_markdown",
    "trials_csv",
    "write_cell",
    "write_outputs",
]
