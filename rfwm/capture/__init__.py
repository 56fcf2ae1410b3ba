"""Reading CSI from capture tools and array files.

Capture tools' logs are parsed with csiread (Intel 5300, Atheros, Nexmon, ESP32,
PicoScenes) after their record framing is checked, so a truncated or corrupt file is
refused with its byte offset; array files are read with NumPy, scipy (MATLAB v5) and h5py
(MATLAB v7.3, HDF5). See ``docs/capture.md``.

Example::

    from rfwm.capture import load_csi

    cap = load_csi("walk.dat")                  # format detected from extension and bytes
    cap.csi.shape, cap.sampling().describe()
"""

from rfwm.capture.capture import CsiCapture, Sampling
from rfwm.capture.registry import FORMAT_CHOICES, FORMATS, CaptureFormat, detect_format, load_csi

__all__ = ["CsiCapture", "Sampling", "CaptureFormat", "FORMATS", "FORMAT_CHOICES", "detect_format", "load_csi"]
