"""Reading simulators' tracks as they come: columns, separators, times, ids, and what the numbers mean.

A tracks table has one row per agent and sample. What is read:

* **Separators**: ``,``, ``;`` (with decimal commas allowed), tab, or runs of spaces,
  sniffed from the header line. Lines starting with ``#`` are comments, except that a
  numeric file's last comment line is its header (JuPedSim's plain ``#ID FR X Y ...``
  output), and a ``#framerate: 16`` comment gives the frame rate of a frame column.
* **Columns** by name, case-insensitive, a ``-PID<n>`` suffix dropped (Vadere's
  processor ids), or as mapped by ``columns`` (``{"agent": "pedestrianId", ...}`` or
  ``"agent=pedestrianId,time=simTime"``). Roles: ``agent``, ``time`` (seconds) or
  ``frame`` (a step number: seconds = frame × dt), ``x``, ``y`` (metres, the simulator's
  ground, z up), and an optional ``heading`` (radians, counter-clockwise from +x) or a
  heading vector ``heading_x``, ``heading_y``.
* **Parquet** files (``.parquet``, with pyarrow: ``pip install "crowdsync[parquet]"``).
* **Ids**: integers, or any text (``ped_4``).

What the numbers mean is checked by :func:`crowdsync.tracks.tracks_from_samples`; each
finding is treated as stated there and counted in :class:`crowdsync.tracks.TracksReport`.
"""

from __future__ import annotations

import csv
import io
import math
import pathlib
import re

import numpy as np

from ._samples import tracks_from_samples
from ._tracks import Tracks, to_simulator

ROLES = ("agent", "time", "frame", "x", "y", "heading", "heading_x", "heading_y")

# Column names the common simulators write, by role (lower case, "-PID<n>" suffixes dropped).
# Relied on: JuPedSim's SqliteTrajectoryWriter table trajectory_data(frame, id, pos_x, pos_y,
# ori_x, ori_y) and jpscore's plain text "#ID FR X Y Z A B ANGLE COLOR" with "#framerate:"
# (its ANGLE is the ellipse's orientation in degrees, so it is not taken as a heading);
# PedPy's (id, frame, x, y); Vadere's output files "pedestrianId simTime startX-PID1
# startY-PID1 ..." (event output; x, y the step's start), "timeStep pedestrianId x y" and
# "pedestrianId,simTime,x,y"; Menge trajectories converted from its SCB files (agent,
# frame, x, y, orientation in radians); PySocialForce-style dumps of get_states()
# (ped/agent_id, frame/step, x, y, vx, vy: vx, vy are not a heading and are ignored).
KNOWN = {
    "agent": ("agent", "id", "agent_id", "agentid", "ped", "ped_id", "pedid", "pedestrian",
              "pedestrianid", "pedestrian_id", "person", "person_id", "track", "track_id", "trackid"),
    "time": ("time", "t", "simtime", "sim_time", "time_s", "seconds", "timestamp"),
    "frame": ("frame", "fr", "frame_id", "timestep", "time_step", "step"),
    "x": ("x", "pos_x", "posx", "position_x", "startx", "x_m", "px"),
    "y": ("y", "pos_y", "posy", "position_y", "starty", "y_m", "py"),
    "heading": ("heading", "orientation", "orient", "yaw", "theta"),
    "heading_x": ("ori_x", "orientation_x", "orient_x", "dir_x", "heading_x"),
    "heading_y": ("ori_y", "orientation_y", "orient_y", "dir_y", "heading_y"),
}

# --- files -----------------------------------------------------------------------------------

def _parse_columns(columns):
    if columns is None:
        return {}
    if isinstance(columns, str):
        pairs = {}
        for part in columns.split(","):
            if not part.strip():
                continue
            role, eq, name = part.partition("=")
            if not eq or not name.strip():
                raise ValueError(f"columns: {part.strip()!r} must be role=column (e.g. agent=pedestrianId)")
            pairs[role.strip()] = name.strip()
        columns = pairs
    out = {}
    for role, name in dict(columns).items():
        if role not in ROLES:
            raise ValueError(f"columns: {role!r} is not a role (expected one of {', '.join(ROLES)})")
        out[role] = str(name)
    return out


def _norm(name):
    return re.sub(r"-pid\d+$", "", name.strip().lstrip("#").strip().lower())


def _pick(where, header, columns):
    """``{role: column index}`` from the header, the mapping first, then the known names."""
    norm = [_norm(h) for h in header]
    raw = [h.strip().lstrip("#").strip() for h in header]
    got = {}
    for role, name in columns.items():
        for i, (r, nm) in enumerate(zip(raw, norm)):
            if name == r or _norm(name) == nm:
                got[role] = i
                break
        else:
            raise ValueError(f"{where}: columns: {role}={name!r}: no such column (the header has "
                             f"{', '.join(raw)})")
    for role, names in KNOWN.items():
        if role in got or (role == "frame" and "time" in got):
            continue
        for nm in names:
            if nm in norm and norm.index(nm) not in got.values():
                got[role] = norm.index(nm)
                break
    missing = [r for r in ("agent", "x", "y") if r not in got]
    if "time" not in got and "frame" not in got:
        missing.insert(1, "time (or frame)")
    if missing:
        raise ValueError(f"{where}:1: header: missing column(s) {', '.join(missing)} (got {', '.join(raw) or 'nothing'}; "
                         "expected agent,time,x,y[,heading], a simulator's names, or columns=role=name,...)")
    if ("heading_x" in got) != ("heading_y" in got):
        got.pop("heading_x", None)
        got.pop("heading_y", None)
    return got, raw


def _numeric(text):
    try:
        float(text.replace(",", "."))
        return True
    except ValueError:
        return False


def _split_text(path):
    """``(header fields, rows of fields, line numbers, delimiter, frame rate or None)``."""
    with open(path, encoding="utf-8-sig", newline="") as fh:
        text = fh.read()
    if "\x00" in text[:4096]:
        raise ValueError(f"{path}: a binary file, not a text table (Parquet files need the .parquet suffix)")
    lines = text.splitlines()
    fps = None
    comments = []
    first = None
    for i, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            comments.append((i, s))
            m = re.match(r"#\s*(framerate|fps|frame rate)\s*[:=]\s*([0-9.eE+-]+)", s, re.IGNORECASE)
            if m:
                fps = float(m.group(2))
            continue
        first = i
        break
    if first is None:
        raise ValueError(f"{path}:1: empty file (expected a header such as agent,time,x,y[,heading])")

    def delimiter(s):
        for d in ("\t", ";", ","):
            if d in s:
                return d
        return None                                          # runs of spaces

    def fields(s, d):
        return s.split() if d is None else next(csv.reader([s], delimiter=d))

    head_line = lines[first].strip()
    d = delimiter(head_line)
    head = fields(head_line, d)
    if all(_numeric(h) for h in head if h.strip()):        # no header line: the last comment is it
        if not comments:
            raise ValueError(f"{path}:{first + 1}: no header line (expected agent,time,x,y[,heading])")
        ci, cs_ = comments[-1]
        head = fields(cs_.lstrip("#").strip(), d)
        body = first
        head_no = ci + 1
    else:
        body = first + 1
        head_no = first + 1
    data, nums = [], []
    if d is None:
        for i in range(body, len(lines)):
            s = lines[i]
            if s.strip() and not s.lstrip().startswith("#"):
                data.append(s.split())
                nums.append(i + 1)
    else:
        keep = [i for i in range(body, len(lines)) if lines[i].strip() and not lines[i].lstrip().startswith("#")]
        nums = [i + 1 for i in keep]
        rows = [lines[i] for i in keep]
        joined = "\n".join(rows)
        counts = np.char.count(np.asarray(rows, dtype=str), d) + 1 if rows else np.zeros(0, int)
        if rows and '"' not in joined and (counts == counts[0]).all():
            # One split of the whole text (no quoting, one field count): ~10x faster than csv's rows.
            data = np.asarray(joined.replace("\n", d).split(d), dtype=object).reshape(len(rows), int(counts[0]))
        else:
            data = list(csv.reader(io.StringIO(joined), delimiter=d))
    return head, data, nums, d, fps, head_no


def _floats(where, texts, lines, field, *, decimal_comma, allow_empty=False):
    a = np.asarray(texts, dtype=object)
    if allow_empty:
        a = np.where(np.char.str_len(a.astype(str)) == 0, "nan", a)
    if decimal_comma:
        a = np.char.replace(a.astype(str), ",", ".")
    try:
        return np.asarray(a, dtype=np.float64) if a.size else np.zeros(0)
    except ValueError:
        for i, t in enumerate(a):
            try:
                float(t)
            except ValueError:
                raise ValueError(f"{where}:{lines[i]}: {field}: {str(texts[i]).strip()!r} is not a number") from None
        raise


def _ids(where, texts, lines):
    """int64 ids where every id is an integer, else the texts (a number with a fraction is refused)."""
    s = np.char.strip(np.asarray(texts, dtype=str))
    try:
        return s.astype(np.int64)
    except ValueError:
        pass
    try:
        v = s.astype(np.float64)
    except ValueError:
        return s                                              # text ids (ped_4)
    frac = v != np.round(v)
    if frac.any() or not np.isfinite(v).all():
        i = int(np.argmax(frac | ~np.isfinite(v)))
        raise ValueError(f"{where}:{lines[i]}: agent: {str(s[i])!r} is not an integer id (numeric ids must be whole)")
    return v.astype(np.int64)


def _parquet(path):
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise ImportError(f'{path}: reading Parquet needs pyarrow: pip install "crowdsync[parquet]" '
                          "(or pip install pyarrow)") from None
    table = pq.read_table(path)
    return table.column_names, {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def read_tracks(path, *, dt: float | None = None, columns=None, time_tolerance: float = 0.25,
                max_speed: float = 12.0, fill_gap: float = 0.25, origin=None) -> Tracks:
    """Reads a tracks table (CSV, TSV, ``;`` or space separated, or Parquet) into :class:`Tracks`.

    What is read and how the samples are checked: this module's docstring.

    Args:
      path: the file (``.parquet`` needs pyarrow; any other suffix is read as text).
      dt: the time grid step in seconds (default inferred from the median step); with a
        frame column and no time column, the seconds per frame (default from a
        ``#framerate:`` comment).
      columns: a mapping of roles to column names, ``{"agent": "pedestrianId", ...}`` or
        ``"agent=pedestrianId,time=simTime"``; unmapped roles use the known names.
      time_tolerance, max_speed, fill_gap, origin: see :func:`tracks_from_samples`.

    Returns:
      :class:`Tracks` in crowdsync's ground frame (x, z = -y) minus its ``origin``, with a
      :class:`TracksReport` in ``report``.

    Raises:
      ValueError: naming the file, line and field of what is wrong.
      ImportError: a Parquet file without pyarrow.
      OSError: the file cannot be read.
    """
    path = pathlib.Path(path)
    cols = _parse_columns(columns)
    fps = None
    if path.suffix.lower() in (".parquet", ".pq"):
        header, table = _parquet(path)
        got, raw = _pick(str(path), header, cols)
        n = len(table[header[0]]) if header else 0
        lines = np.arange(2, n + 2)
        where = f"{path}: row"

        def column(role):
            return table[header[got[role]]]

        def floats(role, allow_empty=False):
            v = column(role)
            try:
                return np.asarray(v, np.float64)
            except (TypeError, ValueError):
                return _floats(where, [("" if t is None else str(t)) for t in v], lines, role,
                               decimal_comma=False, allow_empty=allow_empty)

        raw_ids = column("agent")
        agent = raw_ids.astype(np.int64) if raw_ids.dtype.kind in "iu" else _ids(where, raw_ids.astype(str), lines)
    else:
        header, data, lines, delim, fps, head_no = _split_text(path)
        got, raw = _pick(f"{path}", header, cols)
        width = len(header)
        table = isinstance(data, np.ndarray)
        short = ([0] if data.shape[1] < width else []) if table else [i for i, r in enumerate(data) if len(r) < width]
        if short:
            i = short[0]
            raise ValueError(f"{path}:{lines[i]}: expected {width} fields, got {len(data[i])}")
        where = str(path)
        comma = delim == ";"
        if len(data) == 0:
            raise ValueError(f"{path}:{head_no + 1}: no samples after the header")

        def texts(j):
            return np.char.strip(data[:, j].astype(str)) if table else [r[j].strip() for r in data]

        def floats(role, allow_empty=False):
            if table and not comma:
                try:                  # the common case, without the text copies of the checks
                    return data[:, got[role]].astype(np.float64)
                except ValueError:
                    pass
            return _floats(where, texts(got[role]), lines, role, decimal_comma=comma, allow_empty=allow_empty)

        agent = _ids(where, texts(got["agent"]), lines)
    if len(agent) == 0:
        raise ValueError(f"{path}:2: no samples after the header")
    if "time" in got:
        time = floats("time")
    else:
        step = dt if dt is not None else (1.0 / fps if fps else None)
        if step is None:
            raise ValueError(f"{path}: {raw[got['frame']]}: a frame column and no time column: give dt (--dt), "
                             "the seconds per frame")
        time = floats("frame") * step
        dt = step
    if "heading" in got:
        heading = floats("heading", True)
    elif "heading_x" in got:
        hx, hy = floats("heading_x", True), floats("heading_y", True)
        heading = np.where(np.hypot(hx, hy) > 0, np.arctan2(hy, hx), np.nan)
    else:
        heading = None
    used = tuple((role, raw[i]) for role, i in sorted(got.items(), key=lambda kv: ROLES.index(kv[0])))
    return tracks_from_samples(agent, time, floats("x"), floats("y"), heading, where=where, lines=lines, dt=dt,
                               time_tolerance=time_tolerance, max_speed=max_speed, fill_gap=fill_gap,
                               origin=origin, columns=used)


def write_tracks(path, tracks: Tracks) -> None:
    """Writes :class:`Tracks` as a tracks CSV (the simulator frame: x, y = -z, the origin added back),
    alive samples only."""
    path = pathlib.Path(path)
    o = np.asarray(tracks.origin, np.float64)
    pos, direction = to_simulator(tracks.position + o, np.nan_to_num(tracks.heading))
    ang = np.arctan2(direction[..., 1], direction[..., 0])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["agent", "time", "x", "y", "heading"])
        for k, i in zip(*np.nonzero(tracks.alive)):
            h = "" if not np.isfinite(tracks.heading[k, i]) else repr(float(ang[k, i]))
            w.writerow([tracks.agent[i].item(), repr(float(tracks.time[k])), repr(float(pos[k, i, 0])),
                        repr(float(pos[k, i, 1])), h])


def read_jupedsim(path, **checks) -> Tracks:
    """Reads a JuPedSim SQLite trajectory file (``SqliteTrajectoryWriter``, version 1 or 2).

    Its ``trajectory_data(frame, id, pos_x, pos_y, ori_x, ori_y)`` rows become samples at
    ``frame / fps`` seconds (``fps`` from its ``metadata`` table), headings from the
    orientation vectors.

    Args:
      path: the ``.sqlite`` file.
      **checks: ``time_tolerance``, ``max_speed``, ``fill_gap``, ``origin`` of
        :func:`tracks_from_samples`.

    Raises:
      ValueError: not such a file (naming the missing table or key).
    """
    import sqlite3

    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        try:
            meta = dict(con.execute("SELECT key, value FROM metadata").fetchall())
        except sqlite3.DatabaseError as e:
            raise ValueError(f"{path}: not a JuPedSim trajectory database (metadata: {e})") from None
        if "fps" not in meta:
            raise ValueError(f"{path}: metadata: no 'fps' key (got {', '.join(map(str, meta)) or 'nothing'})")
        fps = float(meta["fps"])
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"{path}: metadata: fps: {meta['fps']!r} must be finite and > 0")
        try:
            rows = np.array(con.execute(
                "SELECT frame, id, pos_x, pos_y, ori_x, ori_y FROM trajectory_data ORDER BY frame, id").fetchall(),
                np.float64).reshape(-1, 6)
        except sqlite3.DatabaseError as e:
            raise ValueError(f"{path}: trajectory_data: {e}") from None
    finally:
        con.close()
    if rows.shape[0] == 0:
        raise ValueError(f"{path}: trajectory_data: no rows")
    frame = rows[:, 0]
    heading = np.arctan2(rows[:, 5], rows[:, 4])
    heading = np.where(np.hypot(rows[:, 4], rows[:, 5]) > 0, heading, np.nan)
    cols = (("agent", "id"), ("frame", "frame"), ("x", "pos_x"), ("y", "pos_y"), ("heading_x", "ori_x"),
            ("heading_y", "ori_y"))
    return tracks_from_samples(rows[:, 1].astype(np.int64), frame / fps, rows[:, 2], rows[:, 3], heading,
                               where=f"{path}: trajectory_data row", dt=1.0 / fps, columns=cols, **checks)
