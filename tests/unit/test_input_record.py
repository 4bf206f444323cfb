"""The companion's input recording (``companion/input_record_io.py``, ``floorhop companion
--record-inputs``) and its offline replay (``tools/replay_inputs.py``): every sample type comes
back equal, a file cut by a kill reads up to its last whole frame, a foreign file is refused, images
are skipped unless asked for, and a replay through ``Pipeline`` is deterministic and equal to the
pipeline fed live."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math

import numpy as np
import pytest

from companion.config import CompanionConfig
from companion.input_record_io import FlushMark, InputRecorder, InputRecordError, read_header, read_inputs
from companion.pipeline import OdometryOutput, Pipeline
from companion.sources import ImageSample, ImuSample, OdometrySample, ScanSample
from companion.sources.samples import AttitudeSample, BaroSample, LocalPositionSample, SweptScanSample
from companion.sources.sim_trajectory import SimulatedFlight, figure_path
from floorhop.config import save_config
from tools import replay_inputs

DURATION_S = 3.0


@pytest.fixture(scope="module")
def flight():
    return SimulatedFlight(figure_path(), DURATION_S, building="lab", seed=3)


@pytest.fixture(scope="module")
def stream(flight):
    return list(flight)


def same(a, b) -> bool:
    """Same type and equal fields (numpy arrays: equal values, dtype and shape; NaN equals NaN)."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.dtype == y.dtype
                    and x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")):
                return False
        elif isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        elif x != y:
            return False
    return True


def every_type() -> list:
    rng = np.random.default_rng(1)
    ang = np.linspace(-2.0, 2.0, 7, dtype=np.float32)
    return [
        AttitudeSample(0.01, 0.02, -0.03, 1.5, np.array([0.1, -0.2, 0.3])),
        AttitudeSample(0.02, 0.02, -0.03, 1.5),  # NaN rates
        ImuSample(0.01, np.array([0.01, 0.02, 0.03]), np.array([0.1, 0.2, -9.8]), frame_id="base_link_frd"),
        ImuSample(0.02, np.zeros(3), np.zeros(3), orientation_wxyz=np.array([1.0, 0.0, 0.0, 0.0])),
        BaroSample(0.05, 101300.5, 21.5),
        BaroSample(0.10, 101300.0),  # NaN temperature
        SweptScanSample(0.1, ang, rng.uniform(0.5, 8.0, 7).astype(np.float32), 0.1, 30.0, time_increment_s=1e-4,
                        stamp_raw_s=123.25),
        SweptScanSample(0.125, ang.copy(), np.full(7, np.inf, np.float32), 0.1, 30.0, time_increment_s=1e-4),  # same angles
        ScanSample(0.15, np.linspace(0.0, 1.0, 5), np.arange(5), 0.0, 10.0, frame_id="front"),  # other angles
        SweptScanSample(0.175, ang, np.ones(7, np.float32), 0.1, 30.0),  # back to the first angles
        ImageSample(0.2, rng.integers(0, 255, (24, 32), dtype=np.uint8)),
        ImageSample(0.3, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), encoding="rgb8"),
        LocalPositionSample(0.2, np.array([1.0, 2.0, -1.0]), np.array([0.1, 0.0, 0.0])),
        OdometrySample(0.3, 1.0, 2.0, 0.5),
    ]


def test_every_sample_type_comes_back_equal_and_flush_marks_where_they_were(tmp_path):
    src = every_type()
    rec = InputRecorder(tmp_path / "in.bin", images=True)
    for s in src[:5]:
        rec.write(s)
    rec.mark_flush()
    for s in src[5:]:
        rec.write(s)
    rec.mark_flush(9.5)
    rec.close()
    got = list(read_inputs(tmp_path / "in.bin"))
    assert len(got) == len(src) + 2
    assert got[5] == FlushMark(0.05) and got[-1] == FlushMark(9.5)  # default: the latest sample time written
    back = [g for g in got if not isinstance(g, FlushMark)]
    for a, b in zip(src, back):
        assert same(a, b), (a, b)
    assert back[6].ranges_m.dtype == np.float32 and back[8].angles_rad.dtype == np.float32
    assert rec.counts["frames"] == len(src) + 2 and rec.counts["bytes"] == (tmp_path / "in.bin").stat().st_size
    assert read_header(tmp_path / "in.bin") == {"images": True}


def test_a_repeated_scan_geometry_is_stored_once(tmp_path, stream):
    scans = [s for s in stream if isinstance(s, ScanSample)][:20]
    rec = InputRecorder(tmp_path / "in.bin")
    for s in scans:
        rec.write(s)
    rec.close()
    per_scan = ((tmp_path / "in.bin").stat().st_size - 40) / len(scans)
    assert per_scan < len(scans[0].ranges_m) * 4 + 600  # ranges plus the pickle's overhead; not the angles
    assert all(s.angles_rad is not None for s in scans)  # the pushed samples are not touched
    for a, b in zip(scans, read_inputs(tmp_path / "in.bin")):
        assert same(a, b)


@pytest.mark.parametrize("cut", ["mid_frame", "mid_length"])
def test_a_cut_file_reads_every_whole_frame_and_warns(tmp_path, caplog, cut):
    src = [s for s in every_type() if not isinstance(s, ImageSample)]
    p = tmp_path / "in.bin"
    rec = InputRecorder(p)
    sizes = []
    for s in src:
        rec.write(s)
        sizes.append(rec.counts["bytes"])
    rec.close()
    whole = sizes[-2]  # the file up to the end of the last-but-one frame
    keep = whole + (2 if cut == "mid_length" else (sizes[-1] - whole) // 2)
    p.write_bytes(p.read_bytes()[:keep])
    with caplog.at_level(logging.WARNING, logger="companion.input_record_io"):
        got = list(read_inputs(p))
    assert len(got) == len(src) - 1
    assert all(same(a, b) for a, b in zip(src, got))
    msg = " ".join(r.getMessage() for r in caplog.records)
    assert f"{keep - whole} bytes dropped" in msg and str(p) in msg


def test_a_file_cut_at_a_frame_boundary_reads_silently(tmp_path, caplog):
    p = tmp_path / "in.bin"
    InputRecorder(p).close()
    with caplog.at_level(logging.WARNING):
        assert list(read_inputs(p)) == []
    assert not caplog.records


def test_a_killed_recorder_has_handed_its_data_to_the_os(tmp_path, stream):
    """Never closed (SIGKILL): everything up to the last 0.5 s of data is already in the file."""
    p = tmp_path / "in.bin"
    rec = InputRecorder(p)
    for s in stream:
        rec.write(s)
    got = list(read_inputs(p))  # read while the recorder still holds its buffer
    assert 0 < len(got) < len(stream)
    assert got[-1].t_s >= stream[-1].t_s - 0.5 - 0.05
    assert all(same(a, b) for a, b in zip(stream, got))
    rec.close()
    assert len(list(read_inputs(p))) == len(stream)


@pytest.mark.parametrize("content, says", [(b"not a recording at all\n", "not a floorhop input recording"),
                                           (b"", "not a floorhop input recording"),
                                           (b"FHINPUTSfloorhop-inputs-9\n{}\n", "floorhop-inputs-9"),
                                           (b"FHINPUTSfloorhop-inputs-1\nnot json\n", "metadata")])
def test_a_wrong_header_is_refused_naming_the_file(tmp_path, content, says):
    p = tmp_path / "odometry.csv"
    p.write_bytes(content)
    with pytest.raises(InputRecordError, match=says) as e:
        list(read_inputs(p))
    assert str(p) in str(e.value)


def test_a_corrupt_whole_frame_is_an_error_not_a_silent_end(tmp_path):
    p = tmp_path / "in.bin"
    rec = InputRecorder(p)
    rec.write(BaroSample(0.0, 101325.0))
    rec.close()
    b = bytearray(p.read_bytes())
    b[-3:] = b"\xff\xfe\xfd"
    p.write_bytes(bytes(b))
    with pytest.raises(InputRecordError, match="frame 0"):
        list(read_inputs(p))


def test_images_are_skipped_and_counted_unless_asked_for(tmp_path):
    src = every_type()
    n_img = sum(isinstance(s, ImageSample) for s in src)
    for images in (False, True):
        p = tmp_path / f"in_{images}.bin"
        rec = InputRecorder(p, images=images)
        for s in src:
            rec.write(s)
        rec.close()
        got = list(read_inputs(p))
        assert sum(isinstance(s, ImageSample) for s in got) == (n_img if images else 0)
        assert len(got) == len(src) - (0 if images else n_img)
        assert rec.counts["images_skipped"] == (0 if images else n_img)
        assert read_header(p) == {"images": images}


# ------------------------------------------------------------------------------ replay
def live_rows(cfg, samples) -> list:
    """What the app's pipeline outputs for ``samples`` pushed live, then one flush."""
    pipe = replay_inputs.build_pipeline(cfg)
    rows = []
    for o in pipe.run(samples):
        if isinstance(o, OdometryOutput):
            e = o.estimate
            rows.append((e.t_s, *e.position_ned_m, e.rpy_rad[2], int(o.from_scan), e.floor_index))
    return rows


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, stream):
    p = tmp_path_factory.mktemp("rec") / "inputs.bin"
    rec = InputRecorder(p)
    for s in stream:
        rec.write(s)
    rec.mark_flush()  # as the app's close() does
    rec.close()
    return p


def test_a_replay_is_deterministic_and_equals_the_live_pipeline(recorded, stream):
    cfg = CompanionConfig()
    a, b = [], []
    counts = replay_inputs.replay(recorded, cfg, pose_rows=a)
    replay_inputs.replay(recorded, cfg, pose_rows=b)
    assert counts["SweptScanSample"] == sum(isinstance(s, SweptScanSample) for s in stream) and counts["FlushMark"] == 1
    assert len(a) > 100 and a == b  # exactly: float equality
    assert a == live_rows(cfg, stream)
    ov = replay_inputs.replay(recorded, cfg.model_copy(update={"pipeline": cfg.pipeline.model_copy(update={"start_north_m": 1.0})}),
                              pose_rows=[])
    assert ov == counts


def test_the_replay_cli_reports_the_error_and_replay_equals_flight(tmp_path, recorded, stream, flight, capsys):
    """A fake flight directory: its recorded odometry is the live pipeline's; the CLI must find the
    replay identical to it and measure both against the truth."""
    from companion.app import Recorder

    (tmp_path / "companion").mkdir()
    (tmp_path / "sim").mkdir()
    (tmp_path / "companion" / "inputs.bin").write_bytes(recorded.read_bytes())
    cfg = CompanionConfig()
    p0, rpy0 = flight.truth(np.array([0.0]))
    cfg.pipeline.start_north_m, cfg.pipeline.start_east_m = float(p0[0, 0]), float(p0[0, 1])
    cfg.pipeline.start_yaw_deg = math.degrees(rpy0[0, 2])
    save_config(cfg, tmp_path / "companion" / "companion_config.yaml")
    rec = Recorder(tmp_path / "companion")
    pipe = replay_inputs.build_pipeline(cfg)
    for o in pipe.run(stream):
        if isinstance(o, OdometryOutput):
            rec.odometry(o.estimate, o.from_scan)
    rec.close()
    t = np.arange(0.0, DURATION_S + 0.005, 0.01)
    pos, _ = flight.truth(t)
    np.savetxt(tmp_path / "sim" / "truth.csv", np.column_stack([t, pos]), delimiter=",", fmt="%.6f",
               header="t_s,north_m,east_m,down_m", comments="")
    out_csv = tmp_path / "poses.csv"
    assert replay_inputs.main([str(tmp_path), "--out", str(out_csv)]) == 0
    text = capsys.readouterr().out
    assert "max horizontal difference 0.000000 m" in text
    lines = {ln.split()[0]: ln for ln in text.splitlines() if ln.split()[:2] in (["replay", "max"], ["flight", "max"])}
    assert lines["replay"].split("max")[1] == lines["flight"].split("max")[1]  # same figures
    err = float(lines["replay"].split("max ")[1].split(" m")[0])
    assert 0.0 < err < 0.2  # a 3 s figure in the lab: centimetres
    assert "SweptScanSample 120" in text
    assert out_csv.read_text() == (tmp_path / "companion" / "odometry.csv").read_text()
    # an override changes the replay (and only the replay)
    assert replay_inputs.main([str(tmp_path), "--set", "pipeline.start_north_m=0.0"]) == 0
    text = capsys.readouterr().out
    assert "max horizontal difference 0.000000 m" not in text


# ------------------------------------------------------------------------------ the app's hooks
def _node_and_laser_payloads(tmp_path, **lockstep):
    """A companion (recording its inputs into tmp_path/inputs.bin, MAVLink to nobody: only the
    laser path is exercised) and a function making the Zenoh laser payload of a lab scan at t."""
    from autopilot_sim.sensors.config import LaserConfig
    from autopilot_sim.sensors.laser import Laser
    from autopilot_sim.world.building_file import load_building
    from autopilot_sim.world.raycast import Raycaster
    from companion.app import CompanionNode
    from floorhop.geometry import euler_to_rot
    from floorhop.msgs import encode_laser_scan

    cfg = CompanionConfig()
    cfg.mavlink.url = "udpout:127.0.0.1:9"
    for k, v in lockstep.items():
        setattr(cfg.lockstep, k, v)
    node = CompanionNode(cfg, use_zenoh=False, record_inputs=tmp_path / "inputs.bin")
    laser = Laser(LaserConfig(), Raycaster(load_building("lab")), np.random.default_rng(0))
    R = euler_to_rot(0.0, 0.0, 0.3)

    def payload(t_s: float):
        return ("laser", encode_laser_scan(laser.scan(t_s, lambda t: (np.tile([4.0, 3.0, -1.0], (len(t), 1)),
                                                                         np.tile(R, (len(t), 1, 1))))))

    return node, payload


def test_the_companion_records_what_it_pushes_and_closes_with_a_flush_mark(tmp_path):
    node, payload = _node_and_laser_payloads(tmp_path)
    for k in range(3):
        node.deliver(payload(k * 0.025))
    node.step(0.0)
    node.close()
    got = list(read_inputs(tmp_path / "inputs.bin"))
    assert [type(g) for g in got] == [SweptScanSample] * 3 + [FlushMark]
    assert got[2].t_s == pytest.approx(0.05) and got[0].ranges_m.dtype == np.float32


def test_a_scan_matched_before_its_attitude_came_is_counted(tmp_path):
    # no ATTITUDE at all: the scans wait lockstep.grace_s (0 here), then are matched anyway; the
    # status counts each such flush (under CPU load they change what the estimator sees)
    node, payload = _node_and_laser_payloads(tmp_path, grace_s=0.0)
    node.deliver(payload(0.0))
    node.step(0.0)  # the scan starts waiting
    assert node.counters["grace_flushes"] == 0 and node.pipeline.pending_scans == 1
    node.step(0.0)  # waited longer than grace_s: matched anyway, counted
    assert node.counters["grace_flushes"] == 1 and node.pipeline.pending_scans == 0
    node.close()
    assert [type(g) for g in read_inputs(tmp_path / "inputs.bin")] == [SweptScanSample, FlushMark, FlushMark]


def test_the_command_lines_take_the_flags(tmp_path):
    from companion import app
    from floorhop.errors import ConfigError
    from mission import fly

    p = argparse.ArgumentParser()
    app.add_arguments(p)
    with pytest.raises(ConfigError, match="--record-inputs"):
        app.run(p.parse_args(["--record-images", "--no-zenoh"]))
    a = p.parse_args(["--record-inputs", "x.bin", "--record-images"])
    assert a.record_inputs == "x.bin" and a.record_images

    class Sc:
        @staticmethod
        def companion_overrides():
            return ["pipeline.start_north_m=1.0"]

    args = fly.companion_args(Sc, 0, "tcp/127.0.0.1:7447", tmp_path, record_inputs=True)
    parsed = p.parse_args(args[1:])
    assert parsed.record_inputs == str(tmp_path / "companion" / "inputs.bin")
    assert "--record-inputs" not in fly.companion_args(Sc, 0, "tcp/127.0.0.1:7447", tmp_path)
    fp = argparse.ArgumentParser()
    fly.add_arguments(fp)
    assert fp.parse_args(["s", "--record-inputs"]).record_inputs is True
    with_images = fly.companion_args(Sc, 0, "tcp/127.0.0.1:7447", tmp_path, record_inputs=True, record_images=True)
    assert p.parse_args(with_images[1:]).record_images
    assert "--record-images" not in args
    assert fp.parse_args(["s", "--record-inputs", "--record-images"]).record_images is True
    from floorhop.errors import FloorhopError
    with pytest.raises(FloorhopError, match="--record-inputs"):
        fly.run(fp.parse_args(["two_floor_return", "--record-images"]))
