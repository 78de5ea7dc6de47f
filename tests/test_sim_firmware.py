"""The simulated firmware, driven through protocol bytes only."""

from __future__ import annotations

import dataclasses

import pytest

from emir_console import protocol as P
from emir_console.protocol import FrameParser, Mode, Telemetry
from emir_console.sim import OUT_OF_RANGE_CM, Firmware, RobotParams, World


class Bench:
    """One stand-alone firmware on a virtual clock, seen through its status bytes."""

    def __init__(self, params: RobotParams | None = None, **options: object) -> None:
        self.fw = Firmware(params, **options)  # type: ignore[arg-type]
        self.t = 0.0
        self.parser = FrameParser()
        self.frames: list[Telemetry] = []

    def send(self, packet: bytes) -> None:
        self.fw.receive(packet, self.t)

    def run(self, seconds: float, heartbeat: bytes | None = None, every_s: float = 0.2) -> None:
        """Advance in 10 ms ticks, sending ``heartbeat`` every ``every_s``."""
        end = self.t + seconds
        next_beat = self.t + every_s
        while self.t < end - 1e-9:
            self.t = min(end, self.t + 0.01)
            self.fw.tick(self.t)
            if heartbeat is not None and self.t >= next_beat - 1e-9:
                self.send(heartbeat)
                next_beat += every_s
            self.collect()

    def collect(self) -> list[Telemetry]:
        new = [f for f in self.parser.feed(self.fw.read()) if isinstance(f, Telemetry)]
        self.frames += new
        return new

    @property
    def last(self) -> Telemetry:
        assert self.frames, "no status received"
        return self.frames[-1]


def streaming(params: RobotParams | None = None, **options: object) -> Bench:
    bench = Bench(params, **options)
    bench.send(P.telemetry(True))
    return bench


HEARTBEAT = P.telemetry(True)
"""A valid command that changes nothing while telemetry is on: feeds the watchdog."""


def test_no_status_until_telemetry_on() -> None:
    bench = Bench()
    bench.run(2.0)
    assert bench.frames == []


def test_telemetry_streams_long_form_at_10_hz_and_stops() -> None:
    bench = streaming()
    bench.run(2.0, HEARTBEAT)
    assert 19 <= len(bench.frames) <= 21
    assert all(f.long_form for f in bench.frames)
    assert len(bench.last.raw) == 36  # '*' + 34 digits + '/'
    assert bench.last.battery_v == pytest.approx(12.4, abs=0.1)
    bench.send(P.telemetry(False))
    n = len(bench.frames)
    bench.run(1.0, P.stop())
    assert len(bench.frames) == n


def test_status_rate_and_short_form_are_configurable() -> None:
    bench = streaming(status_rate_hz=20.0, long_status=False)
    bench.run(1.0, HEARTBEAT)
    assert 19 <= len(bench.frames) <= 21
    assert not bench.last.long_form
    assert len(bench.last.raw) == 32
    assert bench.last.path_count is None


def test_move_drives_both_wheels_and_reports_measured_speed() -> None:
    bench = streaming()
    bench.send(P.move(50, 0))
    bench.run(0.05)
    assert bench.last.mode == Mode.MOVE
    assert bench.last.speed_pct == 0  # the robot has not answered yet
    bench.run(3.0, P.move(50, 0))
    assert bench.last.mode == Mode.MOVE
    assert bench.last.speed_pct == pytest.approx(50, abs=3)
    assert bench.last.rotation_pct == pytest.approx(0, abs=2)
    assert bench.last.left_pwm_pct > 45 and bench.last.right_pwm_pct > 45
    assert bench.last.path_cm is not None and bench.last.path_cm > 20


def test_positive_rotation_drives_right_wheel_forward() -> None:
    bench = streaming()
    bench.run(3.0, P.move(0, 40))
    assert bench.last.left_pwm_pct < -30 < 30 < bench.last.right_pwm_pct
    assert bench.last.rotation_pct == pytest.approx(40, abs=3)
    assert bench.last.angle_deg is not None and bench.last.angle_deg > 0


def test_stop_cuts_pwm_at_once_and_ends_in_mode_0() -> None:
    bench = streaming()
    bench.run(2.0, P.move(60, 0))
    bench.send(P.stop())
    bench.run(0.11)
    assert bench.last.mode == Mode.STOPPED
    assert bench.last.left_pwm_pct == 0 and bench.last.right_pwm_pct == 0
    bench.run(1.0, HEARTBEAT)
    assert bench.last.speed_pct == 0


def test_translate_is_a_job_that_ends_in_mode_0_near_its_distance() -> None:
    bench = streaming()
    bench.send(P.translate(40, 50))
    bench.run(1.0, HEARTBEAT, every_s=0.5)
    assert bench.last.mode == Mode.TRANSLATE
    bench.run(4.0, HEARTBEAT, every_s=0.5)
    assert bench.last.mode == Mode.STOPPED
    assert 40 <= bench.fw.path_m * 100 <= 46  # it stops a little late, like a real one
    assert bench.last.path_cm == pytest.approx(bench.fw.path_m * 100, abs=1.5)


def test_translate_backwards() -> None:
    bench = streaming()
    bench.send(P.translate(-20, 40))
    bench.run(4.0, HEARTBEAT, every_s=0.5)
    assert bench.last.mode == Mode.STOPPED
    assert -25 <= bench.fw.path_m * 100 <= -20


def test_rotate_is_a_job_with_the_doubled_angle() -> None:
    bench = streaming()
    bench.send(P.rotate(90, 40))
    bench.run(0.5, HEARTBEAT, every_s=0.5)
    assert bench.last.mode == Mode.ROTATE
    bench.run(4.0, HEARTBEAT, every_s=0.5)
    assert bench.last.mode == Mode.STOPPED
    assert 90 <= bench.fw.angle_deg <= 100
    assert bench.last.angle_deg == pytest.approx(bench.fw.angle_deg, abs=3)
    bench.send(P.rotate(-91, 40))  # sent as -45: -90 degrees
    bench.run(4.0, HEARTBEAT, every_s=0.5)
    assert abs(bench.fw.angle_deg) <= 12  # turned back to near the start


def test_watchdog_ends_an_unattended_job() -> None:
    bench = streaming()
    bench.send(P.translate(100, 30))
    bench.run(1.2)
    assert bench.last.mode == Mode.STOPPED
    assert bench.fw.path_m < 0.2


def test_jobs_can_outlive_the_watchdog_when_configured() -> None:
    bench = streaming(RobotParams(watchdog_stops_jobs=False))
    bench.send(P.translate(30, 50))
    bench.run(5.0)
    assert 30 <= bench.fw.path_m * 100 <= 36


def test_command_watchdog_stops_after_one_second_without_a_valid_command() -> None:
    bench = streaming()
    bench.send(P.move(40, 0))
    bench.run(0.9)
    assert bench.last.mode == Mode.MOVE
    bench.run(0.2)
    assert bench.last.mode == Mode.STOPPED
    assert bench.last.left_pwm_pct == 0 == bench.last.right_pwm_pct


def test_heartbeat_keeps_the_robot_moving() -> None:
    bench = streaming()
    bench.run(5.0, P.move(40, 0), every_s=0.5)
    assert bench.last.mode == Mode.MOVE


def test_shutdown_watchdog_switches_off_after_120_s() -> None:
    bench = streaming()
    bench.run(119.0)
    assert bench.fw.powered
    n = len(bench.frames)
    assert n > 1000
    bench.run(2.0)
    assert not bench.fw.powered and bench.fw.off_reason == "watchdog"
    count = len(bench.frames)
    bench.run(1.0, P.telemetry(True))
    assert len(bench.frames) == count  # dark: nothing answers


def test_turn_off_goes_dark_and_ignores_everything() -> None:
    bench = streaming()
    bench.run(0.5, P.move(50, 0))
    bench.send(P.turn_off())
    assert not bench.fw.powered and bench.fw.off_reason == "turn-off"
    n_cmds = bench.fw.commands_total
    n_frames = len(bench.frames)
    bench.run(2.0, P.move(50, 0))
    assert len(bench.frames) == n_frames
    assert bench.fw.commands_total == n_cmds
    assert bench.fw.drive.pwm_pct == [0.0, 0.0]
    assert abs(bench.fw.drive.speed_mps[0]) < 0.01


def test_battery_drains_faster_when_driving() -> None:
    idle, driving = streaming(), streaming()
    idle.run(60.0, HEARTBEAT)
    driving.run(60.0, P.move(100, 0))
    used_idle = 2.2 - idle.fw.battery.charge_ah
    used_driving = 2.2 - driving.fw.battery.charge_ah
    assert used_idle == pytest.approx(0.4 * 60 / 3600, rel=0.05)
    assert used_driving > 4 * used_idle
    assert driving.last.battery_v < idle.last.battery_v


def test_battery_cut_off_below_10_5_v() -> None:
    bench = streaming(RobotParams(battery_capacity_ah=0.002))
    bench.run(30.0, P.move(60, 0))
    assert not bench.fw.powered and bench.fw.off_reason == "battery"
    volts = [f.battery_v for f in bench.frames]
    assert volts[0] == pytest.approx(12.3, abs=0.15)
    assert volts[-1] < volts[0] - 1.0
    assert min(volts) >= 10.4  # it went dark rather than report a flat battery
    n = len(bench.frames)
    bench.run(2.0, P.move(60, 0))
    assert len(bench.frames) == n


def test_beep_is_recorded_for_its_duration() -> None:
    bench = Bench()
    bench.t = 1.0
    bench.send(P.beep(15))
    assert bench.fw.is_beeping(1.0) and bench.fw.is_beeping(2.4)
    assert not bench.fw.is_beeping(2.6)


def test_digital_output_and_inputs() -> None:
    bench = streaming()
    bench.send(P.digital_output(3, 1))
    bench.send(P.digital_output(5, 0))
    assert bench.fw.digital_outputs == {3: 1, 5: 0}
    bench.fw.digital_inputs = 0b101
    bench.run(0.3, HEARTBEAT)
    assert bench.last.digital_inputs == 0b101


def test_sensors_off_report_out_of_range() -> None:
    bench = streaming()
    bench.fw.set_readings([20, 21, 22, 23, 24, 25])
    bench.run(0.2, HEARTBEAT)
    assert bench.last.distances_cm == (20, 21, 22, 23, 24, 25)
    bench.send(P.sensors(False))
    bench.fw.set_readings([20, 21, 22, 23, 24, 25])  # the world keeps sampling: ignored
    bench.run(0.2, HEARTBEAT)
    assert bench.last.distances_cm == (OUT_OF_RANGE_CM,) * 6
    assert all(d > P.IR_MAX_CM for d in bench.last.distances_cm)
    bench.send(P.sensors(True))
    bench.fw.set_readings([30] * 6)
    bench.run(0.2, HEARTBEAT)
    assert bench.last.distances_cm == (30,) * 6


def test_min_distance_refuses_forward_but_allows_turning_and_reverse() -> None:
    bench = streaming()
    bench.send(P.set_min_distance(25))
    bench.fw.set_readings([255, 20, 40, 255, 255, 255])  # bb sees something at 20 cm
    bench.run(2.0, P.move(50, 0))
    assert bench.fw.drive.pwm_pct == [0.0, 0.0] and bench.last.mode == Mode.MOVE
    bench.run(2.0, P.move(-40, 0))
    assert bench.last.speed_pct < -30
    bench.run(2.0, P.move(0, 30))
    assert bench.last.rotation_pct > 20
    bench.fw.set_readings([255, 26, 40, 255, 255, 255])
    bench.run(2.0, P.move(50, 0))
    assert bench.last.speed_pct > 40
    bench.send(P.set_min_distance(0))  # 0 switches the check off
    bench.fw.set_readings([255, 5, 5, 255, 255, 255])
    bench.run(1.0, P.move(50, 0))
    assert bench.last.speed_pct > 40


def test_max_speed_and_max_rotation_clamp() -> None:
    bench = streaming()
    bench.send(P.set_max_speed(30))
    bench.send(P.set_max_rotation(20))
    bench.run(3.0, P.move(100, 0))
    assert bench.last.speed_pct == pytest.approx(30, abs=2)
    bench.run(3.0, P.move(0, -100))
    assert bench.last.rotation_pct == pytest.approx(-20, abs=2)


def test_set_azimuth_and_reset_counters() -> None:
    bench = streaming()
    bench.run(2.0, P.move(30, 20))
    bench.send(P.stop())
    bench.run(1.0, HEARTBEAT)
    before = bench.last
    assert before.azimuth_deg > 10 and before.path_count and before.angle_count
    bench.send(P.set_azimuth())
    bench.run(0.3, HEARTBEAT)
    assert bench.last.azimuth_deg == 0
    assert bench.last.path_count == before.path_count  # azimuth only
    bench.send(P.reset_counters())
    bench.run(0.3, HEARTBEAT)
    assert bench.last.path_count == 0 and bench.last.angle_count == 0


def test_path_counter_wraps_as_a_signed_byte() -> None:
    bench = streaming()
    bench.run(8.0, P.move(100, 0))  # ~2.3 m: more than 127 × 1.03 cm
    true_count = int(bench.fw.path_m * 100 / 1.03)
    assert true_count > 127
    assert bench.last.path_count is not None and -128 <= bench.last.path_count <= 127
    # the last status is up to 100 ms old (up to 3 counts at full speed)
    assert 0 <= (true_count - bench.last.path_count) % 256 <= 3


def test_bad_packets_are_ignored_counted_and_do_not_feed_the_watchdog() -> None:
    bench = streaming()
    bench.send(P.move(40, 0))
    bad = [
        b"#01280000/",  # wrong checksum
        b"#0128D8/",  # too short
        b"xx garbage yy",
        P.encode_status([1] * 6, 12.0, 0, 0, 0, 0, 0),  # a status frame, not a command
        b"#070000F9/",  # checksum fine, but there is no command 0x07
    ]
    for packet in bad:
        bench.send(packet)
    assert bench.fw.bad_packets == len(bad)
    assert bench.fw.commands_received == {"telemetry": 1, "move": 1}
    for _ in range(6):
        bench.run(0.2)
        bench.send(b"#01280000/")
    assert bench.last.mode == Mode.STOPPED  # only bad packets for > 1 s


def test_split_packets_are_reassembled() -> None:
    bench = streaming()
    packet = P.move(30, 0)
    bench.send(packet[:4])
    bench.send(packet[4:])
    assert bench.fw.commands_received["move"] == 1


def test_out_of_range_arguments_saturate() -> None:
    bench = streaming()
    raw = P._frame_command(0x01, 0x7F, 0x00)  # speed 127 %: a caller bug on the console side
    bench.run(3.0, raw)
    assert bench.last.speed_pct == pytest.approx(100, abs=3)


def test_counts_commands_by_name() -> None:
    bench = Bench()
    for packet in (P.stop(), P.move(1, 1), P.move(2, 2), P.beep(1), P.reset_counters()):
        bench.send(packet)
    assert bench.fw.commands_received == {"stop": 1, "move": 2, "beep": 1, "reset-counters": 1}
    assert bench.fw.commands_total == 5


def test_flipped_rotation_sign_turns_clockwise() -> None:
    params = {"red": dataclasses.replace(RobotParams(), rotation_flipped=True)}
    world = World(robots=("red",), params=params)
    parser = FrameParser()
    world.write("red", P.telemetry(True))
    for _ in range(10):
        world.write("red", P.move(0, 30))
        world.step(0.2)
    frames = [f for f in parser.feed(world.read("red")) if isinstance(f, Telemetry)]
    assert world.pose("red").heading_rad < -0.3  # clockwise
    assert frames[-1].rotation_pct > 20  # reported in the firmware's own sign
    assert frames[-1].angle_deg is not None and frames[-1].angle_deg > 0
