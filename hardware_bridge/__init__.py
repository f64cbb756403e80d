"""Runs any policy on the real coil array and cameras: wire protocol, driver client, cameras,
real-time runner with its safety layer, telemetry, and the hardware emulator.

The bridge reports camera failures itself (one line, then a safe stop), so OpenCV's and
FFmpeg's own console chatter about a dropped stream is silenced here unless the user has set
``OPENCV_LOG_LEVEL`` or ``OPENCV_FFMPEG_LOGLEVEL``.  This must happen before ``cv2`` is imported.
"""

import os

os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET
