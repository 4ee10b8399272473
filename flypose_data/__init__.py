"""flypose-data: aerial human detection and pose datasets in one COCO person format."""

__version__ = "0.1.0"
