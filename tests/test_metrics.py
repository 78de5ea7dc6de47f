"""Measured figures: filtered, spike-proof, named for what they are; the same live,
headless and in replay."""

from __future__ import annotations

import bisect
import math
from pathlib import Path

import numpy as np
import pytest

from emir_console.calibrate import simulated_calibration
from emir_console.calibration import RangerCorrection, RobotCalibration
from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import parse_script
from emir_console.metrics import (
    ErrorStats,
    FollowerMetrics,
    NoiseCorrectedRms,
    PairFilter,
    RunFigures,
)
from emir_console.protocol import Mode, Telemetry
from emir_console.recorded import RecordedRun
from emir_console.replay import summarise_log

BEHIND = FormationMode.BEHIND


def status(
    bb: float, cc: float, dd: float = 80, ee: float = 80, azimuth_deg: float = 0.0
) -> Telemetry:
    return Telemetry(
        distances_cm=(80, bb, cc, dd, ee, 80),
        battery_v=12.3,
        speed_pct=0,
        rotation_pct=0,
        left_pwm_pct=0,
        right_pwm_pct=0,
        mode=Mode.MOVE,
        digital_inputs=0,
        azimuth_deg=azimuth_deg % 360.0,
    )


def test_noisy_readings_with_spikes_give_the_known_gap_and_plate_angle() -> None:
    """Whole-cm readings of a plate 18 cm away, turned 8°, with Sharp noise and spikes."""
    rng = np.random.default_rng(3)
    true_gap, true_angle = 18.0, 8.0
    half = 7.0 * math.sin(math.radians(true_angle))
    metrics = FollowerMetrics("blue")
    spikes = 0
    for _ in range(500):
        s1, s2 = (true_gap - half + rng.normal(0, 0.4), true_gap + half + rng.normal(0, 0.4))
        if rng.random() < 0.03:  # a spike: anything the ADC can give
            s1 = rng.uniform(10, 80)
            spikes += 1
        metrics.add_telemetry(status(round(s1), round(s2)), BEHIND)
    summary = metrics.summary()
    # RMS of (gap − 17) with a true gap error of 1 cm: about 1 cm, spikes not averaged in.
    assert summary["gap_error_cm"]["rms"] == pytest.approx(1.0, abs=0.15)
    assert summary["gap_error_cm"]["max"] < 3.0
    assert summary["plate_angle_deg"]["rms"] == pytest.approx(true_angle, abs=1.0)
    # The raw pair would put a spike's 90° into the figures; the filter keeps them out.
    assert summary["plate_angle_deg"]["max"] < 20.0
    assert summary["rejected"]["spike"] >= spikes * 0.5
    assert summary["valid_pct"] > 90
    assert summary["in_formation_pct"] == 100.0
    assert summary["loss_events"] == 0


def test_one_spike_is_rejected_and_counted_not_averaged() -> None:
    f = PairFilter(14.0)
    samples = [f.add(17, 17) for _ in range(5)]
    assert [s.valid for s in samples] == [False, False, True, True, True]
    assert {s.why for s in samples[:2]} == {"settling"}
    spike = f.add(60, 17)
    assert not spike.valid and spike.why == "spike"
    after = f.add(17, 17)
    assert after.valid and after.gap_cm == 17.0 and after.plate_angle_deg == 0.0


def test_out_of_range_samples_are_counted_as_such() -> None:
    metrics = FollowerMetrics("blue")
    for _ in range(4):
        metrics.add_telemetry(status(17, 17), BEHIND)
    for _ in range(3):
        metrics.add_telemetry(status(255, 255), BEHIND)
    summary = metrics.summary()
    # The first reading out of range could be a spike; from the second it is a loss.
    assert summary["rejected"]["spike"] == 1 and summary["rejected"]["out of range"] == 2
    assert summary["loss_events"] == 1
    assert summary["status_packets"] == 7 and summary["valid_pct"] == pytest.approx(28.6)
    # In formation for the two valid packets; the "spike" turned out to be the start
    # of the loss (the next packets say so), so it is out with the two lost ones:
    # 2 of the 5 packets since the first valid one.
    assert summary["in_formation_pct"] == 40.0


def test_a_ray_past_the_plates_edge_is_not_read_as_a_turned_plate() -> None:
    f = PairFilter(14.0)
    for _ in range(4):
        f.add(17, 17)
    # cc has passed the leader's edge and sees its side 12 cm further: no plate turned
    # 40° is ever held at 17 cm, so the sample says "off the plate".
    for _ in range(3):
        sample = f.add(17, 29)
    assert not sample.valid and sample.why == "off the plate"
    for _ in range(3):
        sample = f.add(17, 22)  # 19.7°: a turned plate
    assert sample.valid and sample.plate_angle_deg == pytest.approx(19.65, abs=0.01)


def plate_readings(plate_angle_deg: float, gap_cm: float = 17.0) -> tuple[int, int]:
    """The (bb, cc) whole-cm readings of a plate turned by this much at this gap."""
    half = 7.0 * math.tan(math.radians(plate_angle_deg))
    return round(gap_cm - half), round(gap_cm + half)


def curve_with_drifting_azimuths(figures: RunFigures, seconds: float, drift_deg_s: float):
    """A follower trailing its leader round a curve at 10 Hz: the leader turned 12°
    relative, both azimuths turning at 20°/s, the follower's encoders drifting from the
    ground by ``drift_deg_s`` (an unseen wheel mismatch). Yields each packet's sample."""
    for k in range(int(seconds * 10)):
        t = k / 10
        leader_az = 20.0 * t + 12.0
        follower_az = 20.0 * t - drift_deg_s * t
        figures.add_status("red", status(80, 80, azimuth_deg=leader_az), BEHIND)
        bb, cc = plate_readings(12.0)
        yield figures.add_status("blue", status(bb, cc, azimuth_deg=follower_az), BEHIND)


def test_a_plate_angle_the_headings_agree_with_is_kept_through_encoder_drift() -> None:
    figures = RunFigures(["red", "blue"])
    samples = list(curve_with_drifting_azimuths(figures, 20.0, drift_deg_s=4.0))
    # 80° of drift over the run: the offset follows it; nothing is called off the plate.
    assert figures.followers["blue"].rejected["off the plate"] == 0
    assert all(s.valid for s in samples[3:])


def test_a_beam_slid_onto_the_leaders_side_is_off_the_plate_by_the_headings() -> None:
    """A follower 7 cm to one side on a curve: bb slides past the plate's corner onto
    the leader's side and reads 19 cm, not 15. The pair then reads a plausible gap and a
    plate turned −5° where the leader is turned +12°; the rangers alone cannot tell, but
    the robots' azimuths say nothing turned."""
    figures = RunFigures(["red", "blue"])
    list(curve_with_drifting_azimuths(figures, 5.0, drift_deg_s=0.6))
    cc = plate_readings(12.0)[1]
    whys = []
    for k in range(12):
        t = 5.0 + k / 10
        figures.add_status("red", status(80, 80, azimuth_deg=20.0 * t + 12.0), BEHIND)
        sample = figures.add_status("blue", status(19, cc, azimuth_deg=19.4 * t), BEHIND)
        whys.append(sample.why)
    # The jump first looks like a spike (counted as what follows), then off the plate.
    assert whys[-8:] == ["off the plate"] * 8
    # Without azimuths (a firmware that leaves kk at 0) the same readings pass as a plate.
    blind = FollowerMetrics("blue")
    for _ in range(50):
        blind.add_telemetry(status(*plate_readings(12.0)), BEHIND)
    for _ in range(12):
        sample = blind.add_telemetry(status(19, cc), BEHIND)
    assert sample.valid and sample.plate_angle_deg == pytest.approx(-4.09, abs=0.01)


def test_a_flipped_robots_azimuth_is_turned_back_before_the_check() -> None:
    """A robot whose rotation is flipped reports its azimuth the other way round: turned
    back (as the loop turns it back), the side-slid beam is still caught."""
    figures = RunFigures(["red", "blue"], flip_rotation=["blue"])
    cc = plate_readings(12.0)[1]
    whys = []
    for k in range(62):
        t = k / 10
        figures.add_status("red", status(80, 80, azimuth_deg=20.0 * t + 12.0), BEHIND)
        bb = plate_readings(12.0)[0] if k < 50 else 19
        sample = figures.add_status("blue", status(bb, cc, azimuth_deg=-20.0 * t), BEHIND)
        whys.append(sample.why)
    # Taken as it came, the follower would seem to turn against its leader at 40°/s and
    # every sample would be off the plate: turned back, only the slid beam's are.
    assert set(whys[10:50]) == {""}
    assert whys[-8:] == ["off the plate"] * 8


def test_a_steep_plate_the_headings_confirm_is_kept_past_the_unchecked_limit() -> None:
    """Backing up, a follower sat in formation with its leader's plate turned 34°: past
    the 30° that two readings alone are trusted to, but its azimuths confirm it."""
    checked, unchecked = RunFigures(["red", "blue"]), RunFigures(["red", "blue"])
    for k in range(40):
        relative = min(34.0, k)  # the leader turns away over 3.4 s, then holds
        bb, cc = plate_readings(relative)
        checked.add_status("red", status(80, 80, azimuth_deg=relative + 2 * k), BEHIND)
        last = checked.add_status("blue", status(bb, cc, azimuth_deg=2 * k), BEHIND)
        unchecked.add_status("blue", status(bb, cc), BEHIND)
    assert last.valid and last.plate_angle_deg == pytest.approx(34.0, abs=2.0)  # whole cm
    assert unchecked.followers["blue"].latest.why == "off the plate"


def test_time_in_formation_lags_the_truth_symmetrically() -> None:
    """An excursion out of formation costs as long in the figures as in truth."""
    metrics = FollowerMetrics("blue")
    pattern = [17] * 20 + [24] * 10 + [17] * 20
    for gap in pattern:
        metrics.add_telemetry(status(gap, gap), BEHIND)
    summary = metrics.summary()
    # 2 settling packets at the start; then 48 packets, 10 of them out of formation
    # (the jump to 24 is a "spike" first, counted as the "out" that follows, and the
    # return likewise as "in").
    assert summary["in_formation_pct"] == pytest.approx(100 * 38 / 48, abs=0.1)


def test_a_follower_leaving_formation_is_out_from_the_packet_its_rangers_jumped() -> None:
    """The first readings of a real jump look like spikes. They are counted in the state
    the next trusted packet shows, so the excursion is counted from its start (held as
    the old state, they counted a follower that had already left as in formation)."""
    metrics = FollowerMetrics("blue")
    for gap in [17] * 20 + [24] * 10:
        metrics.add_telemetry(status(gap, gap), BEHIND)
    # 2 settling packets at the start; then 28 packets, the last 10 of them out.
    assert metrics.summary()["in_formation_pct"] == pytest.approx(100 * 18 / 28, abs=0.1)
    assert metrics.rejected["spike"] >= 1  # the jump did look like a spike at first


def test_an_isolated_spike_does_not_move_time_in_formation() -> None:
    metrics = FollowerMetrics("blue")
    for gap in [17] * 10 + [40] + [17] * 10:
        metrics.add_telemetry(status(gap, gap), BEHIND)
    assert metrics.rejected["spike"] == 1
    assert metrics.summary()["in_formation_pct"] == 100.0


def test_the_bearing_is_said_to_be_unmeasurable_not_guessed() -> None:
    metrics = FollowerMetrics("blue")
    for _ in range(10):
        metrics.add_telemetry(status(17, 19), BEHIND)
    summary = metrics.summary()
    assert summary["bearing_error_deg"] is None
    assert "not measurable" in summary["not_measured"]["bearing_error_deg"]


def test_beside_uses_the_right_pair_and_a_new_formation_starts_a_new_filter() -> None:
    metrics = FollowerMetrics("blue")
    for _ in range(5):
        metrics.add_telemetry(status(17, 17), BEHIND)
    first = metrics.add_telemetry(status(40, 40, 17, 17), FormationMode.BESIDE)
    assert not first.valid and first.why == "settling"  # not the behind pair's history
    for _ in range(3):
        last = metrics.add_telemetry(status(40, 40, 16, 18), FormationMode.BESIDE)
    assert last.valid and last.gap_cm == 17.0 and last.plate_angle_deg > 0


def test_run_figures_apply_the_calibration_and_ignore_packets_while_off() -> None:
    # bb reads 1.5 cm long, cc 1.0 cm short: calibrated, the plate is square at 17 cm.
    calibration = {
        "blue": RobotCalibration(
            {"bb": RangerCorrection(1.0, -1.5), "cc": RangerCorrection(1.0, 1.0)}
        )
    }
    figures = RunFigures(["red", "blue"], calibration)
    raw = RunFigures(["red", "blue"])
    for _ in range(10):
        figures.add_status("blue", status(18.5, 16), BEHIND)
        raw.add_status("blue", status(18.5, 16), BEHIND)
        figures.add_status("red", status(17, 17), BEHIND)  # the leader has no figures
    for _ in range(5):
        figures.add_status("blue", status(40, 40), FormationMode.OFF)
    calibrated, uncalibrated = figures.summary()["blue"], raw.summary()["blue"]
    assert calibrated["status_packets"] == 10
    assert calibrated["gap_error_cm"]["max"] == pytest.approx(0.0)
    assert calibrated["plate_angle_deg"]["max"] == pytest.approx(0.0)
    # atan(2.5 / 14): two parallel rays meet a turned plate L·tan θ apart.
    assert uncalibrated["plate_angle_deg"]["rms"] == pytest.approx(10.12, abs=0.01)
    view = figures.view("blue")
    assert view is not None and view.latest is not None and view.latest.gap_cm == 17.0
    assert figures.view("red") is None


def test_the_same_log_gives_the_same_figures_headless_and_in_replay(tmp_path: Path) -> None:
    log = tmp_path / "run.jsonl"
    # A fitted calibration, as run --calibrate makes: its numbers must reach the log
    # exactly (a header that rounded them made replay differ in the third decimal).
    calibration = simulated_calibration(("red", "blue"), BEHIND, vary_seed=4)
    assert calibration["blue"].correction("bb").offset_cm != 0.0
    summary = run_simulated(
        RunOptions(
            script=parse_script("t,x,y\n0,0,40\n3,40,40\n6,0,0\n"),
            log=log,
            calibration=calibration,
            world={"vary_seed": 4},
        )
    )
    replayed = summarise_log(log)
    assert replayed["config"]["calibration"] == {"blue": calibration["blue"].as_dict()}
    assert replayed["followers"] == summary["followers"]
    # The replay viewer computes its panels' figures with the same code, to the digit.
    run = RecordedRun.load(log)
    assert run.figures.summary()["blue"] == {
        k: v for k, v in summary["followers"]["blue"].items() if k != "truth"
    }
    shown = [m["blue"] for m in run.measured if m["blue"] is not None]
    assert shown and shown[-1].valid_pct is not None
    # Its panels show the readings corrected, as the live console's did.
    snap = run.snapshot_at(run.end_s)
    times, frames = run.telemetry["blue"]
    raw = frames[bisect.bisect_right(times, snap.t_s) - 1].distances_cm
    assert snap.robots[1].telemetry.distances_cm == calibration["blue"].apply(raw)
    assert snap.robots[1].telemetry.distances_cm != raw
    assert snap.robots[1].calibrated and not snap.robots[0].calibrated


def test_a_log_without_the_calibration_would_give_other_figures(tmp_path: Path) -> None:
    """The header's calibration is what makes replay match: without it, it differs."""
    import json

    log = tmp_path / "run.jsonl"
    calibration = {"blue": RobotCalibration({"bb": RangerCorrection(1.0, -2.0)})}
    run_simulated(
        RunOptions(script=parse_script("t,x,y\n0,0,30\n4,0,0\n"), log=log, calibration=calibration)
    )
    lines = log.read_text().splitlines()
    header = json.loads(lines[0])
    del header["config"]["calibration"]
    stripped = tmp_path / "stripped.jsonl"
    stripped.write_text("\n".join([json.dumps(header), *lines[1:]]) + "\n")
    with_cal = summarise_log(log)["followers"]["blue"]
    without = summarise_log(stripped)["followers"]["blue"]
    assert with_cal["plate_angle_deg"] != without["plate_angle_deg"]


def test_the_rms_figures_take_the_rangers_noise_out() -> None:
    """A straight run truly 2° off, read through whole-cm Sharp noise: the plain RMS of
    the plate angle is mostly noise; the corrected figure is the plate's."""
    rng = np.random.default_rng(11)
    true_angle = 2.0
    half = 7.0 * math.sin(math.radians(true_angle))
    metrics = FollowerMetrics("blue")
    for _ in range(600):
        s1 = 17.0 - half + rng.normal(0, 0.7)
        s2 = 17.0 + half + rng.normal(0, 0.7)
        metrics.add_telemetry(status(round(s1), round(s2)), BEHIND)
    plate = metrics.summary()["plate_angle_deg"]
    assert plate["rms_uncorrected"] > 2 * true_angle  # the noise, reported as an error
    assert plate["rms"] == pytest.approx(true_angle, abs=0.6)
    # Two rays 14 cm apart, each σ ≈ 0.75 cm with rounding: σ(θ) ≈ 4.3°.
    assert plate["noise_rms"] == pytest.approx(4.3, abs=0.6)
    gap = metrics.summary()["gap_error_cm"]
    assert gap["rms"] < 0.25 < gap["rms_uncorrected"]  # the true gap error is 0


def test_noise_correction_keeps_a_moving_signal_and_breaks_at_invalid_samples() -> None:
    rng = np.random.default_rng(5)
    stats = NoiseCorrectedRms()
    truth = []
    for k in range(2000):
        value = 10.0 * math.sin(2 * math.pi * k / 200)  # a slow swing, RMS 7.07
        truth.append(value)
        stats.add(value + rng.normal(0, 3.0))
        if k % 50 == 49:
            stats.break_run()
    true_rms = math.sqrt(sum(v * v for v in truth) / len(truth))
    assert stats.raw_rms == pytest.approx(math.hypot(true_rms, 3.0), rel=0.05)
    assert stats.rms == pytest.approx(true_rms, rel=0.05)
    assert stats.noise_var == pytest.approx(9.0, rel=0.15)
    # A jump across an invalid sample is not noise: the run restarts there.
    jumpy = NoiseCorrectedRms()
    for k in range(40):
        jumpy.add(0.0 if k < 20 else 30.0)
        if k == 19:
            jumpy.break_run()
    assert jumpy.noise_var == 0.0 and jumpy.rms == pytest.approx(30.0 / math.sqrt(2))
    # Too few runs of three to estimate the noise: the plain RMS, said so.
    short = NoiseCorrectedRms()
    for v in (1.0, 2.0, 3.0):
        short.add(v)
    assert short.noise_var is None and short.as_dict(ErrorStats())["noise_rms"] is None


def test_a_planned_move_in_a_log_is_not_counted_as_a_loss(tmp_path: Path) -> None:
    """A log's steps with the follower "moving to place" after a switch to beside (its
    flank pair sees nothing yet, by design): replay and the viewer count no loss there,
    as the live loop does not; the same packets with the follower not moving are one."""
    import json

    log = tmp_path / "run.jsonl"
    run_simulated(RunOptions(script=parse_script("t,x,y\n0,0,30\n6,0,0\n"), log=log))
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    t_switch = 3.0

    def switched(moving: bool) -> Path:
        out = tmp_path / f"switched_{moving}.jsonl"
        rows = []
        for record in lines:
            if record["type"] == "step" and record["t"] >= t_switch:
                record = {**record, "formation": "beside"}
                if moving:
                    terms = dict(record["terms"])
                    terms["blue"] = {**terms["blue"], "state": "moving to place"}
                    record["terms"] = terms
            rows.append(json.dumps(record))
        out.write_text("\n".join(rows) + "\n")
        return out

    for moving, losses in ((True, 0), (False, 1)):
        path = switched(moving)
        assert summarise_log(path)["followers"]["blue"]["loss_events"] == losses
        assert RecordedRun.load(path).figures.summary()["blue"]["loss_events"] == losses
