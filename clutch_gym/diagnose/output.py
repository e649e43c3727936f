"""The diagnosis' output folder, replaced as a whole so its files always come from one run.

A run writes every result file into a fresh temporary folder beside the target
(``.NAME.diagnose-PID-RANDOM.tmp``, same file system) and then swaps it into place:

* target absent: one ``rename``;
* target present: on Linux one ``renameat2(RENAME_EXCHANGE)`` swaps the two folders
  atomically and the temporary name, now holding the previous set, is deleted; elsewhere the
  previous folder is renamed aside (``.NAME.diagnose-PID-RANDOM.old``), the new one renamed in,
  the old one deleted.

A kill at any instant therefore leaves at the target either the previous complete set or the
new one (on the fallback path, for the instant between its two renames, no folder -- the
previous set then sits in the ``.old`` folder and the next run renames it back). Leftover
temporary and ``.old`` folders of processes that no longer run are removed by the next run;
those of a live process (a concurrent diagnosis) are left alone.

Every file of a set carries the same ``run_id`` (``diagnosis.json``, the headers of
``fitted_params.toml`` and ``report.md``, and the marker file :data:`MARKER`).

An existing target is replaced only when it is a diagnosis output (it holds :data:`MARKER`,
or only files a diagnosis writes) or empty: ``--out ~/data`` must not delete ``~/data``.
"""

from __future__ import annotations

import os
import re
import shutil
import time
import uuid
from pathlib import Path

from clutch_gym.files import replace_dir

#: marker file of a diagnosis output folder; holds the run id
MARKER = ".clutch-gym-diagnosis"
#: files a diagnosis writes (an older run's folder without the marker holds only these)
OUTPUT_FILES = ("diagnosis.json", "report.md", "fitted_params.toml", "residuals.png",
                "fit_before_after.png", "mismatch_map.png")


class OutputError(ValueError):
    """The output folder cannot be used (a file, a symlink, a folder with other content)."""


def new_run_id() -> str:
    return time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:8]


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # someone else's live process
        return True
    return True


class OutputFolder:
    """The target folder of one diagnosis run: checked up front, staged, swapped in."""

    def __init__(self, target: str | os.PathLike):
        target = Path(target).absolute()
        if target.name in ("", ".", ".."):
            target = target.resolve()
        self.target = target
        self.run_id = new_run_id()
        self.staging: Path | None = None
        self._leftover = re.compile(
            re.escape(f".{target.name}.diagnose-") + r"(\d+)-[0-9a-f]+\.(tmp|old)")

    # ---- before the work ---------------------------------------------------------------
    def check(self) -> None:
        """Refuse a target the run could not replace, before any work is done."""
        t = self.target
        if t.is_symlink():
            raise OutputError(f"--out {t}: a symlink; give the folder itself")
        if t.exists() and not t.is_dir():
            raise OutputError(f"--out {t}: exists and is a file, not a folder; give a folder "
                              "(it is created, or replaced as a whole by the new results)")
        if not t.parent.is_dir():
            if t.parent.exists():
                raise OutputError(f"--out {t}: {t.parent} is not a folder")
        self.recover()
        if t.is_dir():
            entries = [p.name for p in t.iterdir()]
            foreign = [n for n in entries if n != MARKER and n not in OUTPUT_FILES
                       and not n.endswith(".tmp")]
            if foreign and MARKER not in entries:
                raise OutputError(
                    f"--out {t}: holds files a diagnosis does not write ({len(foreign)}, e.g. "
                    f"{sorted(foreign)[0]!r}); the results replace the folder as a whole, so "
                    "give a new or empty folder")

    def recover(self) -> None:
        """Undo what a killed run left: put an aside previous set back where the target is
        missing, delete temporary and aside folders of processes that no longer run."""
        parent = self.target.parent
        if not parent.is_dir():
            return
        left = []
        for p in parent.iterdir():
            m = self._leftover.fullmatch(p.name)
            if m and p.is_dir() and not p.is_symlink() and not _pid_alive(int(m.group(1))):
                left.append((p, m.group(2)))
        if not self.target.exists():
            olds = sorted((p for p, kind in left if kind == "old"),
                          key=lambda p: p.stat().st_mtime)
            if olds:
                os.rename(olds[-1], self.target)
                left = [(p, k) for p, k in left if p != olds[-1]]
        for p, _ in left:
            shutil.rmtree(p, ignore_errors=True)

    # ---- writing ---------------------------------------------------------------------
    def stage(self) -> Path:
        """A fresh temporary folder beside the target, with the marker; write results here."""
        self.target.parent.mkdir(parents=True, exist_ok=True)
        name = f".{self.target.name}.diagnose-{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp"
        self.staging = self.target.parent / name
        self.staging.mkdir()
        (self.staging / MARKER).write_text(f"run_id = {self.run_id}\n")
        return self.staging

    def commit(self) -> Path:
        """Swap the staged folder in (module docstring); returns the target."""
        tmp, final = self.staging, self.target
        if tmp is None:
            raise RuntimeError("nothing staged")
        # the aside name is one recover() knows, should a kill strand the previous set there
        replace_dir(tmp, final, aside=tmp.with_name(tmp.name[: -len(".tmp")] + ".old"))
        self.staging = None
        return final

    def abandon(self) -> None:
        """Delete the staged folder (the run failed before it was complete)."""
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
