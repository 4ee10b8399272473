"""flypose-data: aerial human detection and pose datasets in one COCO person format."""

__version__ = "0.1.0"

import os as _os

# OpenCV prints '[ WARN ...]' lines of its own (an unreadable file, say) that would land between
# this tool's messages; each problem is reported here once, in words. Read when cv2 first loads.
_os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
