"""One source for the codes the compiled CPU frame shares with Python.

The C++ (crowdsync/_engine/fast) does not write the slot statuses, phases, entry rules,
footstep and anomaly bits or the limits: the build generates them into ``codes.h`` from the
Python enums, and the loader checks the values the library was compiled with against
Python, refusing a library that differs and naming the constant. These tests break one
constant on purpose and see the check fire.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys
import textwrap

import pytest

from crowdsync._engine import fast as F
from crowdsync._engine import state as S
from crowdsync._engine.algebra import Phase
from crowdsync._engine.codes import Anomaly, Entry, Footstep, SlotStatus

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_every_code_has_its_message():
    for enum_ in (SlotStatus, Entry, Footstep, Anomaly):
        for m in enum_:
            assert isinstance(m.message, str) and len(m.message) > 10, f"{enum_.__name__}.{m.name}"
    assert Entry["SAME"] == 2 and Entry(1) is Entry.BEST and SlotStatus.ACTIVE == 2
    assert int(Anomaly.DROPPED | Anomaly.CUT) == 72


def test_the_generated_header_holds_every_constant():
    text = F.codes_header()
    want = F.constants()
    assert want["MAX_A"] == F.MAX_SLOTS and want["MAX_CROSSINGS"] == S.MAX_CROSSINGS
    assert want["AGE_MAX"] == S.AGE_MAX and want["PhaseCode.ERR"] == Phase.ERR and want["Entry.SAME"] == Entry.SAME
    assert want["POSE_MAX_J"] == F.POSE_MAX_JOINTS
    assert len(want) == 5 + len(SlotStatus) + len(Phase) + len(Entry) + len(Footstep) + len(Anomaly)
    listed = dict(re.findall(r'X\("([\w.]+)", cs::(\w+)\)', text))
    assert set(listed) == set(want)
    for name, symbol in listed.items():  # each symbol is defined with the Python value
        assert re.search(rf"\b{symbol} = {want[name]}\b", text), name


def test_the_sources_retype_no_code():
    for name in F.SOURCES:
        text = (F.source_folder() / name).read_text()
        for enum_ in ("SlotStatus", "PhaseCode", "Entry", "Footstep", "Anomaly"):
            assert not re.search(rf"\benum\s+{enum_}\b", text), f"{name} defines enum {enum_}: it is generated"
        for limit in ("MAX_A", "MAX_K", "MAX_CROSSINGS", "AGE_MAX", "POSE_MAX_J"):
            assert not re.search(rf"constexpr\s+\w+\s+{limit}\s*=", text), f"{name} defines {limit}: it is generated"


def test_check_constants_names_the_one_that_differs():
    text = "".join(f"{k}={v};" for k, v in F.constants().items())
    F.check_constants(text)  # the generated values pass
    with pytest.raises(F.BuildError, match=r"has Entry.SAME = 3, the Python codes 2"):
        F.check_constants(text.replace("Entry.SAME=2;", "Entry.SAME=3;"))
    with pytest.raises(F.BuildError, match=r"has no MAX_K \(Python: 16\)"):
        F.check_constants(text.replace("MAX_K=16;", ""))
    with pytest.raises(F.BuildError, match=r"has Entry.LATER = 3, unknown to Python"):
        F.check_constants(text + "Entry.LATER=3;")


def test_the_loaded_library_is_checked(monkeypatch):
    # The compiled library's own table, against a Python side with one limit changed.
    if not F.available():
        pytest.skip(f"the compiled CPU frame is not available: {F.reason()}")
    path = F._load().path
    want = F.constants()
    monkeypatch.setattr(F, "constants", lambda: {**want, "MAX_A": 15})
    with pytest.raises(F.BuildError, match=r"cs_constants: the compiled frame has MAX_A = 16, the Python codes 15"):
        F._Loaded(path)


def test_a_library_built_with_a_broken_constant_refuses_to_load(tmp_path):
    # A real build whose generated header holds one wrong value (Entry.SAME = 3): the
    # loader refuses it and says which constant; the crowd then runs the XLA engine.
    if not F.available():
        pytest.skip(f"the compiled CPU frame is not available: {F.reason()}")
    script = textwrap.dedent("""
        from crowdsync._engine import fast as F
        good = F.codes_header
        F.codes_header = lambda: good().replace("ENTRY_SAME = 2,", "ENTRY_SAME = 3,")
        print("available", F.available())
        print("reason", F.reason().splitlines()[0])
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("CROWDSYNC_REQUIRE_FAST", "CROWDSYNC_FAST")}
    env.update(XDG_CACHE_HOME=str(tmp_path), CROWDSYNC_NO_CACHE="1")
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=900,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "available False" in done.stdout, done.stdout
    assert "reason cs_constants: the compiled frame has Entry.SAME = 3, the Python codes 2" in done.stdout
    assert "FastPathWarning" in done.stderr and "Entry.SAME = 3" in done.stderr


def test_a_codes_h_beside_the_sources_is_refused(tmp_path, monkeypatch):
    for name in F.SOURCES:
        (tmp_path / name).write_text((F.source_folder() / name).read_text())
    (tmp_path / "codes.h").write_text("// a stale copy\n")
    monkeypatch.setenv(F.SOURCES_ENV, str(tmp_path))
    if F._compiler() is None:
        pytest.skip("no C++ compiler")
    with pytest.raises(F.BuildError, match=r"codes.h beside the sources would shadow the generated one"):
        F.build()
    (tmp_path / "engine.cc").unlink()
    (tmp_path / "codes.h").unlink()
    with pytest.raises(F.BuildError, match=rf"{F.SOURCES_ENV}: {re.escape(str(tmp_path))} has no engine.cc"):
        F.build()
