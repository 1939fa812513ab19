"""The archive: SQLite by default, PostgreSQL by URL (a server started here, or skipped)."""

import os
import shutil
import socket
import subprocess
import tempfile
import time

import pytest

from bayescal.errors import InputError
from bayescal.fleet.archive import entry_from_calibration, open_archive
from bayescal.fleet.history import history
from bayescal.io.arrayfile import array_from_dict


def _entry(cal, tmp_path, build="b1", shift=0.0, name="calibration.json"):
    from bayescal.io.calibfile import write_calibration

    cal = type(cal)(**{**vars(cal)})
    path = tmp_path / f"{build}-{shift}-{name}"
    cal.sensors = {s: dict(q) for s, q in cal.sensors.items()}
    s2 = dict(cal.sensors["s2"]["offset_nT"])
    s2["mean"] = [float(s2["mean"][0]) + shift, *list(s2["mean"][1:])]
    s2["sd"] = [0.5, 0.5, 0.5]
    cal.sensors["s2"]["offset_nT"] = s2
    write_calibration(cal, path)
    array = array_from_dict({"name": "cross4-demo", "reference": "s1",
                             "field": {"total_nT": 54000.0},
                             "sensors": [{"name": f"s{k}", "serial": f"X{k}",
                                          "position_m": p} for k, p in
                                         zip(range(1, 5), cal.positions.tolist(), strict=True)]})
    return entry_from_calibration(build, cal, array, str(path))


def _exercise(url, cal, tmp_path):
    arch = open_archive(url)
    try:
        e1 = _entry(cal, tmp_path, shift=0.0)
        assert arch.record(e1) is not None
        assert arch.record(e1) is None                     # the same calibration: once
        assert arch.record(_entry(cal, tmp_path, shift=10.0)) is not None
        rows = arch.rows(serial="X2")
        assert {r["sensor"] for r in rows} == {"s2"} and len(rows) == 13 * 2
        h = history(arch, serial="X2")
        x = [c for c in h.changes if c.quantity == "offset_nT" and c.component == 0]
        assert len(x) == 1 and abs(x[0].delta - 10.0) < 1e-9 and x[0].drift
        assert x[0].sd == pytest.approx(0.5 * 2**0.5)
    finally:
        arch.close()


def test_sqlite_archive(cross_cal_ls, tmp_path):
    _exercise(str(tmp_path / "a.sqlite"), cross_cal_ls, tmp_path)
    with pytest.raises(InputError, match="no such archive"):
        open_archive(str(tmp_path / "none.sqlite"), create=False)
    (tmp_path / "junk.sqlite").write_text("not a database")
    with pytest.raises(InputError, match=r"cannot open the archive|not a bayescal archive"):
        open_archive(str(tmp_path / "junk.sqlite"), create=False)


@pytest.fixture
def postgres_url():
    """A PostgreSQL server on 127.0.0.1 started for the test (skipped when it cannot be)."""
    pytest.importorskip("psycopg")
    initdb, pg_ctl = shutil.which("initdb"), shutil.which("pg_ctl")
    if not initdb or not pg_ctl:
        pytest.skip("PostgreSQL server binaries (initdb, pg_ctl) not installed")
    user = []
    if os.geteuid() == 0:                 # the server refuses to run as root
        try:
            import pwd

            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no 'postgres' user")
        user = ["runuser", "-u", "postgres", "--"]
    d = tempfile.mkdtemp(prefix="bayescal-pg-")
    if user:
        shutil.chown(d, "postgres")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    data = os.path.join(d, "data")
    r = subprocess.run([*user, initdb, "-D", data, "-A", "trust", "-U", "postgres"],
                       capture_output=True, text=True)
    if r.returncode:
        shutil.rmtree(d, ignore_errors=True)
        pytest.skip(f"initdb failed: {r.stderr[-300:]}")
    r = subprocess.run([*user, pg_ctl, "-D", data, "-w", "-t", "60", "-l",
                        os.path.join(d, "log"), "-o",
                        f"-p {port} -k {d} -c listen_addresses=127.0.0.1", "start"],
                       capture_output=True, text=True)
    if r.returncode:
        shutil.rmtree(d, ignore_errors=True)
        pytest.skip(f"the PostgreSQL server did not start: {r.stderr[-300:]}")
    try:
        time.sleep(0.5)
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*user, pg_ctl, "-D", data, "-m", "fast", "-w", "stop"],
                       capture_output=True)
        shutil.rmtree(d, ignore_errors=True)


def test_postgresql_archive(postgres_url, cross_cal_ls, tmp_path):
    _exercise(postgres_url, cross_cal_ls, tmp_path)
