"""The 3D viewer (viser), an adapter fed from the telemetry hub; it holds no control state."""

from hd2ctl.viewer.scene import Pose, Viewer, start_viewer

__all__ = ["Pose", "Viewer", "start_viewer"]
