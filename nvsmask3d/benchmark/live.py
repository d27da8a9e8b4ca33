"""The live table of a running benchmark: scenes × stage (queued / training / evaluating / done / failed), times.

The table is built from the scenes' status files and the jobs' states, so it shows the same thing whether the
workers run here or on SLURM nodes. A job that ended while its scene was still training or evaluating (killed by
SLURM, out of memory, a worker that died) turns its scene to failed, with the job's state and last error line.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from rich.live import Live
from rich.markup import escape
from rich.table import Table

from nvsmask3d.benchmark.files import last_error_line, read_status, relative_to_folder, worker_log, write_status
from nvsmask3d.benchmark.launchers import job_finished, scheduler_state
from nvsmask3d.benchmark.processes import current_status
from nvsmask3d.console import CONSOLE

STYLE = {"queued": "dim", "training": "yellow", "evaluating": "cyan", "done": "green", "failed": "bold red",
         "stale": "bold magenta"}


def _fmt_s(seconds: Optional[float]) -> str:
    if seconds is None:
        return ""
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}" if seconds >= 3600 else \
        f"{seconds // 60}:{seconds % 60:02d}"


def stage_times(status: Dict, now: float) -> Dict[str, Optional[float]]:
    """Seconds spent training and evaluating so far (a running stage counts up to ``now``)."""
    stage, started = status.get("stage"), status.get("started")
    train_s, eval_s = status.get("train_s"), status.get("eval_s")
    if stage == "training" and started:
        train_s = now - started
    if stage == "evaluating" and started:
        eval_s = now - started - (train_s or 0.0)
    return {"train": train_s, "eval": eval_s}


def status_table(output: Path, scenes: Sequence[str], title: str = "nvsmask3d benchmark") -> Table:
    """The rich table of every scene's stage, configuration, times, job and note (error line for failures; a
    running stage whose worker is gone shows as stale, see :func:`~nvsmask3d.benchmark.processes.stale_reason`)."""
    now = time.time()
    table = Table(title=title, expand=False)
    for col in ("scene", "stage", "configuration", "train", "eval", "job", "note"):
        table.add_column(col, overflow="fold", max_width=70 if col == "note" else None)
    counts: Dict[str, int] = {}
    for scene in scenes:
        st = current_status(output, scene)
        stage = st.get("stage", "queued")
        counts[stage] = counts.get(stage, 0) + 1
        times = stage_times(st, now) if stage != "stale" else {"train": st.get("train_s"), "eval": st.get("eval_s")}
        config = st.get("config") or ""
        if st.get("progress"):
            config = f"{config} ({st['progress']})"
        note = st.get("error") or st.get("note") or ""
        if stage in ("failed", "stale") and st.get("log"):
            note = f"{note}\nlog: {worker_log(output, scene)}"
        table.add_row(escape(scene), f"[{STYLE.get(stage, '')}]{escape(stage)}", escape(config), _fmt_s(times["train"]),
                      _fmt_s(times["eval"]), escape(str(st.get("job_id") or "")), escape(note))
    table.caption = "  ".join(f"{k}: {counts[k]}" for k in ("queued", "training", "evaluating", "done", "failed",
                                                            "stale")
                              if counts.get(k))
    return table


def reconcile(output: Path, scene: str, job_finished: bool, job_state: str, job_log: Optional[str]) -> Dict:
    """A scene whose job ended while the scene was unfinished becomes failed (job state and last error line)."""
    st = read_status(output, scene)
    if not job_finished or st.get("stage") in ("done", "failed"):
        return st
    logs = [p for p in (job_log, str(worker_log(output, scene))) if p]
    line = next((ln for ln in (last_error_line(Path(p)) for p in logs) if ln), None)
    error = f"job ended ({job_state}) while the scene was {st.get('stage', 'queued')}"
    if line:
        error += f": {line}"
    return write_status(output, scene, stage="failed", error=error,
                        log=st.get("log") or relative_to_folder(output, worker_log(output, scene)),
                        finished=time.time())


def watch(output: Path, scenes: Sequence[str], launched: List, refresh_s: float = 2.0, live: bool = True) -> None:
    """Show the live table until every job has ended, then settle the scenes of jobs that died."""
    def settle() -> bool:
        finished = {id(lj): job_finished(lj) for lj in launched}
        for scene in scenes:
            mine = [lj for lj in launched if scene in lj.scenes]
            # A scene is settled only when every job that could run it has ended (local workers share scenes).
            if mine and all(finished[id(lj)] for lj in mine):
                last = mine[-1]
                reconcile(output, scene, True, scheduler_state(last), str(last.launcher.log_path(last.job, "stderr")))
        return all(finished.values())

    if not live or not CONSOLE.is_terminal:
        last = None
        while not settle():
            line = status_table(output, scenes).caption
            if line != last:
                CONSOLE.print(f"[dim]{time.strftime('%H:%M:%S')}[/dim] {escape(line)}", soft_wrap=True)
                last = line
            time.sleep(refresh_s)
    else:
        with Live(status_table(output, scenes), console=CONSOLE, refresh_per_second=1) as view:
            while not settle():
                view.update(status_table(output, scenes))
                time.sleep(refresh_s)
            view.update(status_table(output, scenes))
    CONSOLE.print(status_table(output, scenes))
