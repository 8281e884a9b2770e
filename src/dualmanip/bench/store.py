"""The result store: one SQLite file, one row per finished episode, written the moment it finishes.

Each insert is its own transaction (SQLite's journal makes it atomic), keyed by (task, setting, method,
seed): a run killed at any point keeps every episode that finished, and a rerun of the same command skips
them — nothing is repeated, lost or stored twice. The file records its schema version and the run
configuration (episode time limit, latency policy); a store from another schema or made under another
configuration is refused, so results measured under different conditions never mix in one table.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from dualmanip.errors import ConfigError, DualManipError

SCHEMA = "dualmanip-bench/5"
# older rows read with what they lack empty: schema 2 no config, 3 no scoring or failure class, 4 no
# grasp refusals
READABLE = ("dualmanip-bench/2", "dualmanip-bench/3", "dualmanip-bench/4", SCHEMA)


class StoreError(DualManipError):
    """A result store cannot be used: another schema, another run configuration, or not a store."""


_COLUMNS = (
    ("task", "TEXT NOT NULL"),
    ("setting", "TEXT NOT NULL"),
    ("method", "TEXT NOT NULL"),
    ("seed", "INTEGER NOT NULL"),
    ("success", "INTEGER NOT NULL"),
    ("reason", "TEXT NOT NULL"),
    ("method_status", "TEXT NOT NULL"),
    ("crashed", "INTEGER NOT NULL"),
    ("sim_time_s", "REAL"),
    ("wall_time_s", "REAL"),
    ("geometric_updates", "INTEGER"),
    ("replans", "INTEGER"),
    ("rejected_grasps", "INTEGER"),
    ("adaptation_latency_s", "TEXT NOT NULL"),  # JSON list of seconds
    ("perturbation_events", "TEXT NOT NULL"),  # JSON list
    ("notes", "TEXT NOT NULL"),  # JSON list
    ("adaptations", "TEXT NOT NULL"),  # JSON list of {frame_s, start_s, ready_s, latency_s, outcome}
    ("timeline", "TEXT NOT NULL"),  # JSON object: plan_ready_s, first_grasp_approved_s, … (None: never)
    ("latency", "TEXT NOT NULL"),  # JSON object: how computation was charged (mode, profile digest)
    ("config", "TEXT NOT NULL"),  # JSON object: the resolved RunConfig the episode ran under
    ("config_hash", "TEXT NOT NULL"),  # its digest
    ("scoring", "TEXT NOT NULL"),  # JSON object: placement errors against the simulator's truth (mm)
    ("failure", "TEXT NOT NULL"),  # why it failed, in one class ("" on success)
    ("grasp_refusals", "TEXT NOT NULL"),  # JSON object: initial-grasp candidates refused, by the check that refused
    ("git_rev", "TEXT NOT NULL"),
    ("finished_at", "TEXT NOT NULL"),
)
_JSON = {
    "adaptation_latency_s",
    "perturbation_events",
    "notes",
    "adaptations",
    "timeline",
    "latency",
    "config",
    "scoring",
    "grasp_refusals",
}


@dataclass(frozen=True)
class EpisodeRow:
    task: str
    setting: str
    method: str
    seed: int
    success: bool
    reason: str
    method_status: str
    crashed: bool
    sim_time_s: float | None
    wall_time_s: float | None
    geometric_updates: int
    replans: int
    rejected_grasps: int
    adaptation_latency_s: list[float]
    perturbation_events: list[str]
    notes: list[str]
    adaptations: list[dict[str, object]]
    timeline: dict[str, float | None]
    latency: dict[str, object]
    config: dict[str, object]
    config_hash: str
    git_rev: str
    finished_at: str
    scoring: dict[str, float] = field(default_factory=dict)
    failure: str = ""
    grasp_refusals: dict[str, int] = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.task, self.setting, self.method, self.seed)


def git_revision() -> str:
    """The working tree's commit (``+dirty`` when it has uncommitted changes), or "unknown"."""
    try:
        root = Path(__file__).resolve().parents[3]
        rev = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        return (rev + ("+dirty" if dirty else "")) if rev else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


class ResultStore:
    """``ResultStore(path, run_config)``: opens (or creates) the store; see the module docstring."""

    def __init__(self, path: Path, run_config: Mapping[str, object]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        config_json = json.dumps(dict(run_config), sort_keys=True)
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None)  # autocommit; explicit transactions
            self._db.execute("PRAGMA journal_mode=WAL")
            tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path} is not a benchmark store ({exc}); pass another --store") from exc
        if not tables:
            cols = ", ".join(f"{n} {t}" for n, t in _COLUMNS)
            self._db.execute("BEGIN IMMEDIATE")  # all or nothing: a half-made store never exists
            self._db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
            self._db.execute(f"CREATE TABLE episodes ({cols}, PRIMARY KEY (task, setting, method, seed))")
            self._db.executemany("INSERT INTO meta VALUES (?, ?)", [("schema", SCHEMA), ("run_config", config_json)])
            self._db.execute("COMMIT")
        else:
            meta = dict(self._db.execute("SELECT key, value FROM meta").fetchall()) if "meta" in tables else {}
            if meta.get("schema") != SCHEMA:
                raise StoreError(
                    f"{self.path} has schema {meta.get('schema', 'none')!r}, this version writes {SCHEMA!r}; "
                    "pass another --store (or move the old one aside)"
                )
            if meta.get("run_config") != config_json:
                raise StoreError(
                    f"{self.path} was made under another configuration ({meta.get('run_config')}; now {config_json}); "
                    "results measured under different conditions must not mix: pass another --store"
                )
        self.run_config = json.loads(config_json)

    def keys(self) -> set[tuple[str, str, str, int]]:
        return {tuple(r) for r in self._db.execute("SELECT task, setting, method, seed FROM episodes")}

    def add(self, row: EpisodeRow) -> bool:
        """Store one finished episode atomically; False (and nothing written) if its key is already stored."""
        values = [
            json.dumps(getattr(row, n)) if n in _JSON else (int(v) if isinstance(v := getattr(row, n), bool) else v)
            for n, _ in _COLUMNS
        ]
        qs = ", ".join("?" for _ in _COLUMNS)
        try:
            self._db.execute("BEGIN IMMEDIATE")
            cur = self._db.execute(f"INSERT OR IGNORE INTO episodes VALUES ({qs})", values)
            self._db.execute("COMMIT")
        except sqlite3.Error as exc:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
            raise StoreError(f"could not write to {self.path}: {exc}") from exc
        return cur.rowcount == 1

    def rows(self) -> list[EpisodeRow]:
        names = [n for n, _ in _COLUMNS]
        out = []
        for r in self._db.execute(f"SELECT {', '.join(names)} FROM episodes ORDER BY task, setting, method, seed"):
            out.append(_row_of(dict(zip(names, r, strict=True))))
        return out

    def __iter__(self) -> Iterator[EpisodeRow]:
        return iter(self.rows())

    def close(self) -> None:
        self._db.close()


def read_store(path: Path) -> tuple[dict[str, object], list[EpisodeRow]]:
    """A store's run configuration and rows, read-only, whatever configuration it was made under (and from
    an older schema: its rows carry no config)."""
    path = Path(path)
    if not path.is_file():
        raise StoreError(f"no benchmark store at {path}")
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        meta = dict(db.execute("SELECT key, value FROM meta").fetchall())
        if meta.get("schema") not in READABLE:
            raise StoreError(
                f"{path} has schema {meta.get('schema', 'none')!r}, this version reads {', '.join(READABLE)}"
            )
        have = [r[1] for r in db.execute("PRAGMA table_info(episodes)")]
        names = [n for n, _ in _COLUMNS if n in have]
        raw = db.execute(f"SELECT {', '.join(names)} FROM episodes ORDER BY task, setting, method, seed").fetchall()
        db.close()
    except sqlite3.DatabaseError as exc:
        raise StoreError(f"{path} is not a benchmark store ({exc})") from exc
    rows = []
    for r in raw:
        d: dict[str, object] = {
            "config": "{}",
            "config_hash": "",
            "scoring": "{}",
            "failure": "",
            "grasp_refusals": "{}",
            **dict(zip(names, r, strict=True)),
        }
        rows.append(_row_of(d))
    return json.loads(meta["run_config"]), rows


def _row_of(d: dict[str, object]) -> EpisodeRow:
    for n in _JSON:
        d[n] = json.loads(str(d[n]))
    d["success"], d["crashed"] = bool(d["success"]), bool(d["crashed"])
    return EpisodeRow(**d)  # type: ignore[arg-type]


def check_writable(path: Path) -> None:
    if path.exists() and path.is_dir():
        raise ConfigError(f"--store {path} is a directory; give a file path such as outputs/bench/results.sqlite")
