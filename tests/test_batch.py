"""``aamclone batch``: job files, and real clips cloned on a Dask LocalCluster (outputs equal to
the serial ``clone`` command's, a corrupt input isolated, a killed worker survived, a rerun that
does nothing)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from aamclone.batch import (
    BatchOptions,
    format_report,
    is_done,
    read_jobs,
    record_path,
    run_batch,
)
from aamclone.cli import main
from aamclone.errors import JobFileError
from aamclone.video import open_frames


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _frames(path: Path) -> list[np.ndarray]:
    with open_frames(path) as frames:
        return [np.array(f.image) for f in frames]


# -- job files -------------------------------------------------------------------------------

def test_rows_sharing_a_source_make_one_job(tmp_path):
    (tmp_path / "clips").mkdir()
    jobs_csv = _write(tmp_path / "jobs.csv",
                      "source,target,method,gain,head_motion,output\n"
                      "clips/a.mp4,t1.aam,,,,\n"
                      "clips/b.mp4,t1.aam,map,1.5,0.5,\n"
                      "\n"
                      "clips/a.mp4,photos,substitute,,,mine/a_sub\n")
    jobs = read_jobs(jobs_csv, tmp_path / "out")
    assert [j.source.name for j in jobs] == ["a.mp4", "b.mp4"]
    a, b = jobs
    assert [r.line for r in a.rows] == [2, 5]
    # relative paths from the job file's folder; outputs from OUT_DIR, .mp4 added
    assert a.source == tmp_path / "clips" / "a.mp4"
    assert a.rows[0].output == (tmp_path / "out" / "a_t1.mp4").absolute()
    assert a.rows[1].output == (tmp_path / "out" / "mine" / "a_sub.mp4").absolute()
    assert a.rows[1].method == "substitute" and a.rows[0].method is None
    assert (b.rows[0].method, b.rows[0].gain, b.rows[0].head_motion) == ("map", 1.5, 0.5)


@pytest.mark.parametrize("text, message", [
    ("", "empty"),
    ("source,target,colour\na.mp4,b.mp4,red\n", "unknown column(s) 'colour'"),
    ("source,output\na.mp4,x.mp4\n", "no 'target' column"),
    ("source,target\n", "no jobs"),
    ("source,target\na.mp4,\n", "jobs.csv:2: empty target"),
    ("source,target,method\na.mp4,b.aam,warp\n", "jobs.csv:2: method must be one of"),
    ("source,target,gain\na.mp4,b.aam,lots\n", "jobs.csv:2: gain must be a number"),
    ("source,target,head_motion\na.mp4,b.aam,2\n", "head_motion must be in [0, 1]"),
    ("source,target\na.mp4,b.aam\nx/a.mp4,b.aam\n", "jobs.csv:3: output"),
    ("source,target\na.mp4,b.aam,extra\n", "jobs.csv:2: 3 cells for 2 columns"),
])
def test_bad_job_files_are_refused_with_file_and_line(tmp_path, text, message):
    jobs_csv = _write(tmp_path / "jobs.csv", text)
    with pytest.raises(JobFileError) as err:
        read_jobs(jobs_csv, tmp_path / "out")
    assert message in str(err.value) and "jobs.csv" in str(err.value)


def test_missing_job_file_is_one_line_error(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "none.csv"), "-o", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "none.csv: cannot read the job file" in err and "Traceback" not in err


def test_malloc_trim_threshold_of_the_nanny_is_relaxed():
    code = "from aamclone.batch import relax_malloc_trim; print(relax_malloc_trim())"
    env = {k: v for k, v in os.environ.items() if k != "MALLOC_TRIM_THRESHOLD_"}
    plain = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, check=True).stdout.strip()
    nanny = subprocess.run([sys.executable, "-c", code],
                           env={**env, "MALLOC_TRIM_THRESHOLD_": "65536"},
                           capture_output=True, text=True, check=True).stdout.strip()
    assert (plain, nanny) == ("False", "True")


# -- on a LocalCluster, with real clips ------------------------------------------------------

@pytest.fixture(scope="module")
def batch_run(tmp_path_factory, clone_models, videos):
    """One batch of lp_d18 onto two targets (one of them twice, with another method), and a
    corrupt source; then the serial ``clone`` commands of the same rows."""
    folder = tmp_path_factory.mktemp("batch")
    (folder / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + os.urandom(3000))
    d18, d10, d0 = (clone_models[k][0] for k in ("d18", "d10", "d0"))
    src = videos / "lp_d18.mp4"
    jobs_csv = _write(folder / "jobs.csv",
                      "source,target,method,source_model,output\n"
                      f"{src},{d10},,{d18},\n"
                      f"{src},{d0},,{d18},\n"
                      f"{folder / 'broken.mp4'},{d10},,{d18},\n"
                      f"{src},{d0},map,{d18},d18_d0_map\n")
    out = folder / "out"
    argv = ["batch", str(jobs_csv), "-o", str(out), "--max-frames", "40", "--workers", "2"]
    keys = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
            "MALLOC_TRIM_THRESHOLD_")
    before = {k: os.environ.get(k) for k in keys}
    status = main(argv)
    # The nannies' thread settings do not stay in this process's environment (numba would
    # refuse to compile anything after them).
    assert {k: os.environ.get(k) for k in keys} == before
    serial = folder / "serial"
    clone = ["clone", str(src), "--source-model", d18, "--max-frames", "40", "--threads", "1"]
    assert main([*clone, "--target", d10, "--target", d0, "-o", str(serial / "x.mp4")]) == 0
    assert main([*clone, "--target", d0, "--method", "map",
                 "-o", str(serial / "map.mp4")]) == 0
    return dict(folder=folder, out=out, status=status, serial=serial, argv=argv,
                jobs_csv=jobs_csv)


def test_batch_outputs_equal_the_serial_clone_commands(batch_run):
    out, serial = batch_run["out"], batch_run["serial"]
    pairs = [("lp_d18_d10.mp4", "x_d10.mp4"), ("lp_d18_d0.mp4", "x_d0.mp4"),
             ("d18_d0_map.mp4", "map.mp4")]
    for mine, theirs in pairs:
        a, b = _frames(out / mine), _frames(serial / theirs)
        assert len(a) == len(b) == 40
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    # the map row is another method, not a copy of the default one
    assert not np.array_equal(_frames(out / "lp_d18_d0.mp4")[20],
                              _frames(out / "d18_d0_map.mp4")[20])


def test_corrupt_input_fails_its_own_row_only(batch_run):
    out = batch_run["out"]
    assert batch_run["status"] == 1
    with open(out / "failed.csv", newline="") as f:
        failed = list(csv.DictReader(f))
    assert len(failed) == 1 and failed[0]["source"].endswith("broken.mp4")
    assert "broken.mp4" in failed[0]["reason"]
    names = sorted(p.name for p in out.iterdir() if p.is_file())
    assert names == sorted(["d18_d0_map.mp4", "d18_d0_map.mp4.json", "failed.csv",
                            "lp_d18_d0.mp4", "lp_d18_d0.mp4.json", "lp_d18_d10.mp4",
                            "lp_d18_d10.mp4.json", "summary.csv"])
    with open(out / "summary.csv", newline="") as f:
        summary = list(csv.DictReader(f))
    assert [r["status"] for r in summary] == ["done", "done", "failed", "done"]
    assert all(float(r["fps"]) > 0 for r in summary if r["status"] == "done")


def test_records_of_earlier_versions_still_count(batch_run):
    """A record written before CloneSettings (the clone's settings as ``method`` and
    ``mapping``, the clamp as ``k``) still marks its output done, unless a setting differs.
    The records are left in that layout: the rerun below must skip them too."""
    out = batch_run["out"]
    rows = {r.output.name: r for j in read_jobs(batch_run["jobs_csv"], out) for r in j.rows}
    for name, method in (("lp_d18_d10.mp4", "map-residual"), ("lp_d18_d0.mp4", "map-residual"),
                         ("d18_d0_map.mp4", "map")):
        row = rows[name]
        record = json.loads(record_path(row.output).read_text())
        settings = record["settings"]
        options = BatchOptions(tracking=settings["tracking"], max_frames=settings["max_frames"],
                               crf=settings["crf"], preset=settings["preset"])
        assert is_done(row, options.row_settings(row))
        del settings["clone"]
        settings["method"] = method
        settings["mapping"] = {"k": 3.0, "ellipsoid": False, "residual_weight": 1.0,
                               "appearance_residual": None, "gain": 1.0, "region_gains": None,
                               "appearance_gain": 1.0, "head_motion": 1.0,
                               "renderer": "texture", "appearance_detail": 1.0,
                               "background": "still"}
        record_path(row.output).write_text(json.dumps(record, indent=1) + "\n")
        assert is_done(row, options.row_settings(row))
        other = BatchOptions(settings=options.settings.replace(k=2.0), tracking=options.tracking,
                             max_frames=options.max_frames)
        assert not is_done(row, other.row_settings(row))


def test_rerun_of_finished_rows_does_nothing(batch_run, capsys):
    folder, out = batch_run["folder"], batch_run["out"]
    with open(batch_run["jobs_csv"]) as f:
        lines = [ln for ln in f if "broken" not in ln]
    good = _write(folder / "good.csv", "".join(lines))
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main(["batch", str(good), "-o", str(out), "--max-frames", "40"]) == 0
    printed = capsys.readouterr().out
    assert "0 written, 3 already done (skipped), 0 failed" in printed
    after = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    for name in ("lp_d18_d10.mp4", "lp_d18_d0.mp4", "d18_d0_map.mp4"):
        assert after[name] == before[name]
    assert "failed.csv" not in after  # no failure in this run: the old list is gone
    assert "RSS after each job" not in printed  # no job ran: no cluster was started
    # other settings make it a different output: it is done again
    jobs = read_jobs(good, out)
    report = run_batch(jobs, out, BatchOptions(max_frames=20), workers=1,
                       show_progress=False)
    assert report.count("done") == 3 and report.count("skipped") == 0
    assert len(_frames(out / "lp_d18_d10.mp4")) == 20
    assert "d10.aam  done" in format_report(report)


def test_killed_worker_is_retried_without_partial_files(tmp_path, clone_models, videos):
    d18, d10 = clone_models["d18"][0], clone_models["d10"][0]
    jobs_csv = _write(tmp_path / "jobs.csv", "source,target,source_model\n"
                      f"{videos / 'lp_d18.mp4'},{d10},{d18}\n")
    out = tmp_path / "out"
    killed: list[int] = []

    def kill_the_writer() -> None:
        # The encoder's temporary file carries the writing process's id: kill that worker
        # while it is half way through the clip.
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            for p in out.glob(".lp_d18_d10.part-*.mp4") if out.is_dir() else []:
                if p.stat().st_size > 100_000:
                    pid = int(p.name.split("part-")[1].split(".")[0])
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    break
            time.sleep(0.05)

    killer = threading.Thread(target=kill_the_writer, daemon=True)
    killer.start()
    report = run_batch(read_jobs(jobs_csv, out), out, BatchOptions(), workers=2,
                       show_progress=False)
    killer.join(5)
    assert killed, "the job finished before a worker could be killed"
    assert report.count("done") == 1, format_report(report)
    assert report.jobs[0].worker.split(":")[1] != str(killed[0])
    names = sorted(p.name for p in out.iterdir() if p.is_file())
    assert names == ["lp_d18_d10.mp4", "lp_d18_d10.mp4.json", "summary.csv"]
    assert len(_frames(out / "lp_d18_d10.mp4")) == 216
    assert record_path(out / "lp_d18_d10.mp4").is_file()


def test_batch_on_an_existing_scheduler(tmp_path, clone_models, videos):
    from distributed import Client, LocalCluster

    d18, d10 = clone_models["d18"][0], clone_models["d10"][0]
    jobs_csv = _write(tmp_path / "jobs.csv", "source,target,source_model,gain\n"
                      f"{videos / 'lp_d18.mp4'},{d10},{d18},0.5\n")
    out = tmp_path / "out"
    # A cluster of someone else's: its nanny keeps distributed's MALLOC_TRIM_THRESHOLD_.
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address="127.0.0.1:0") as c, \
            Client(c) as client:
        report = run_batch(read_jobs(jobs_csv, out), out, BatchOptions(max_frames=15),
                           scheduler=c.scheduler_address, show_progress=False)
        assert report.count("done") == 1, format_report(report)
        env = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
        assert list(env.values()) == ["65536"]  # left as it is; the workers relaxed glibc's
    assert len(_frames(out / "lp_d18_d10.mp4")) == 15
