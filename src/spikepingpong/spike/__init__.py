"""The spike camera: the .dat format, a sensor simulator, reconstruction, and contact measurement."""

from spikepingpong.spike.io import DatFile, SpikeFormatError, geometry_warning, read_dat, write_dat
from spikepingpong.spike.measure import ContactMeasurement, MeasureConfig, measure_contact
from spikepingpong.spike.reconstruct import demosaic, psnr, tfi, tfp
from spikepingpong.spike.sensor import PRESETS, SensorConfig, SpikeSensor, preset

__all__ = ["PRESETS", "ContactMeasurement", "DatFile", "MeasureConfig", "SensorConfig", "SpikeFormatError",
           "SpikeSensor", "demosaic", "geometry_warning", "measure_contact", "preset", "psnr", "read_dat", "tfi",
           "tfp", "write_dat"]
