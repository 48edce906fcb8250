"""Regenerate the EGM golden datagrams: `python tests/golden/make_egm_golden.py`.

Only rerun after a deliberate change to the codec; the tests compare our encoder's bytes to these
files and check every field with an independent wire-format reader.
"""

from pathlib import Path

from spikepingpong.control.egm import encode_robot, encode_sensor

HERE = Path(__file__).parent / "egm"
CASES = {
    "sensor_speed.bin": lambda: encode_sensor(7, 1234, [10.0, -20.0, 30.5, -40.0, 50.0, -60.25],
                                              [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
    "sensor_nospeed.bin": lambda: encode_sensor(1, 4, [0.0, -25.0, 15.0, 0.0, 60.0, 0.0]),
    "robot_running.bin": lambda: encode_robot(42, 168, [0.5, -25.0, 15.0, 1.0, 60.0, 359.0]),
    "robot_motors_off.bin": lambda: encode_robot(0, 0, [0.0] * 6, motors_on=False, mci_running=False,
                                                 rapid_running=False),
}

if __name__ == "__main__":
    HERE.mkdir(exist_ok=True)
    for name, make in CASES.items():
        (HERE / name).write_bytes(make())
        print("wrote", HERE / name)
