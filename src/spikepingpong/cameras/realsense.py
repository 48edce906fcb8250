"""An Intel RealSense RGB-D camera (D4xx) behind the controller's `Camera` protocol.

Colour at 640 x 480, 60 Hz (BGR, as OpenCV and the simulated camera give it) with the depth stream
aligned to it by the SDK, the colour stream's intrinsics read from the device, and each frame's time
mapped to the controller's clock. The controller runs on it unchanged: `read(now)` polls (it never waits
for a frame) and hands each frame over once, as the simulated camera's does. Aligning the depth and
copying the images costs a few ms a frame in the caller's thread: give the camera its own thread where
the caller also keeps the 4 ms EGM cycle.

Needs the SDK's Python wrapper: `pip install 'spikepingpong[hardware]'` (pyrealsense2), which on Debian
needs `libusb-1.0-0` (apt). Nothing here is exercised against a device in this project's tests: they drive
it with a stand-in for the SDK's module that follows the documented pyrealsense2 API.

Time: a frame's time comes from the SDK in one of three domains (`get_frame_timestamp_domain`):
- `global_time` (the SDK's default on D4xx) and `system_time`: host wall-clock ms; mapped to the
  controller's clock (`clock`, time.monotonic by default) by the wall-minus-clock offset read at arrival;
- `hardware_clock`: the camera's own ms with an unknown origin; mapped by the smallest arrival-minus-
  timestamp seen so far (a running minimum: the offset plus the shortest delay from exposure to arrival),
  less `hardware_latency_s`, that shortest delay as measured for the device (0 unless given: the times are
  then late by it). The camera first asks every sensor for the SDK's global time
  (`global_time_enabled`), which makes this case rare.
The SDK's timestamp marks the start of the readout; where the device reports both the
`sensor_timestamp` (the middle of the exposure) and the `frame_timestamp` metadata (us, device clock),
their difference moves the time to the middle of the exposure, which the filter expects (DESIGN §5).
"""

from __future__ import annotations

import importlib
import time
import warnings
from collections.abc import Callable

import numpy as np

from spikepingpong.interfaces import Frame

INSTALL_HINT = ("pyrealsense2 is not installed: pip install 'spikepingpong[hardware]' (on Debian it needs "
                "libusb-1.0-0: apt install libusb-1.0-0)")


class RealSenseError(RuntimeError):
    """The SDK is missing, no device is connected, or the device does not stream as asked."""


def load_sdk():
    """The pyrealsense2 module, or a RealSenseError that says how to install it."""
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError as exc:
        raise RealSenseError(f"{INSTALL_HINT} ({exc})") from None


def list_devices(rs=None) -> list[dict[str, str]]:
    """The connected RealSense devices: name, serial number, firmware and USB type of each."""
    rs = rs or load_sdk()
    out = []
    for dev in rs.context().query_devices():
        def info(key, dev=dev) -> str:
            k = getattr(rs.camera_info, key)
            return str(dev.get_info(k)) if dev.supports(k) else ""

        out.append({"name": info("name"), "serial": info("serial_number"), "firmware": info("firmware_version"),
                    "usb": info("usb_type_descriptor")})
    return out


class RealSenseCamera:
    """A RealSense D4xx streaming colour and aligned depth. `serial` picks a device (the only one if None);
    `clock` is the controller's clock (s). `close()` stops the stream."""

    def __init__(self, serial: str | None = None, width: int = 640, height: int = 480, fps: int = 60,
                 clock: Callable[[], float] = time.monotonic, rs=None, max_frames_per_read: int = 8,
                 hardware_latency_s: float = 0.0):
        self.rs = rs or load_sdk()
        rs = self.rs
        devices = list_devices(rs)
        if not devices:
            raise RealSenseError("no RealSense camera is connected (see 'spikepingpong cameras')")
        if serial is not None and serial not in {d["serial"] for d in devices}:
            raise RealSenseError(f"no RealSense camera with serial {serial}; connected: "
                                 + ", ".join(f"{d['name']} {d['serial']}" for d in devices))
        self.clock, self.max_frames = clock, int(max_frames_per_read)
        self.hardware_latency_s = float(hardware_latency_s)
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        config = rs.config()
        if serial is not None:
            config.enable_device(serial)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.bgr8, self.fps)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        self.pipeline = rs.pipeline()
        try:
            profile = self.pipeline.start(config)
        except RuntimeError as exc:
            raise RealSenseError(f"the RealSense does not stream colour and depth at {self.width}x{self.height} "
                                 f"{self.fps} Hz ({exc})") from None
        device = profile.get_device()
        for sensor in getattr(device, "query_sensors", lambda: [])():  # host-synchronised timestamps
            try:
                if sensor.supports(rs.option.global_time_enabled):
                    sensor.set_option(rs.option.global_time_enabled, 1)
            except (RuntimeError, AttributeError):
                pass  # an SDK or sensor without the option: the hardware clock's mapping below applies
        self.depth_scale_m = float(device.first_depth_sensor().get_depth_scale())
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        self.dist = np.asarray(list(intr.coeffs)[:5], float)  # Brown-Conrady: OpenCV's k1 k2 p1 p2 k3
        model = str(getattr(intr, "model", "brown_conrady")).lower().replace(" ", "_")
        if np.any(self.dist != 0) and ("brown_conrady" not in model or "inverse" in model):
            warnings.warn(f"the colour stream's distortion model is {model}, not OpenCV's forward Brown-Conrady: "
                          "its coefficients are used as they are", stacklevel=2)
        self.dropped = 0  # frames the device numbered but this process never received
        self._last_number: int | None = None
        self.align = rs.align(rs.stream.color)
        self._hw_offset: float | None = None  # s: controller clock minus the camera's clock (hardware domain)
        self.frames_read = 0

    def intrinsics(self):
        from spikepingpong.perception.calibration import Intrinsics

        return Intrinsics(self.K, self.dist, self.width, self.height)

    def _time(self, color, arrival: float) -> float:
        """The frame's mid-exposure time on the controller's clock (s)."""
        rs = self.rs
        t = float(color.get_timestamp()) / 1000.0
        md = rs.frame_metadata_value
        if color.supports_frame_metadata(md.sensor_timestamp) and color.supports_frame_metadata(md.frame_timestamp):
            t += (float(color.get_frame_metadata(md.sensor_timestamp))
                  - float(color.get_frame_metadata(md.frame_timestamp))) / 1e6
        domain = color.get_frame_timestamp_domain()
        if domain == rs.timestamp_domain.hardware_clock:
            offset = arrival - t
            self._hw_offset = offset if self._hw_offset is None else min(self._hw_offset, offset)
            return t + self._hw_offset - self.hardware_latency_s
        return t - (time.time() - self.clock())  # host wall clock -> the controller's clock

    def read(self, now: float) -> list[Frame]:
        out: list[Frame] = []
        for _ in range(self.max_frames):
            frames = self.pipeline.poll_for_frames()
            if not frames:
                break
            arrival = self.clock()
            aligned = self.align.process(frames)
            color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
            if not color or not depth:
                continue  # a frameset missing a stream: dropped, as a frame the camera never sent
            number = getattr(color, "get_frame_number", None)
            if number is not None:
                n = int(number())
                if self._last_number is not None and n > self._last_number + 1:
                    self.dropped += n - self._last_number - 1
                self._last_number = n
            bgr = np.asanyarray(color.get_data()).copy()
            z = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(self.depth_scale_m)
            z[z == 0] = np.nan  # no depth
            out.append(Frame(bgr, z, self._time(color, arrival), arrival))
            self.frames_read += 1
        return out

    def close(self) -> None:
        try:
            self.pipeline.stop()
        except RuntimeError:
            pass  # already stopped
