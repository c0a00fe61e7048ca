"""Reference trajectories: position, velocity and acceleration in the earth frame."""

from rov_companion.trajectory.base import ReferencePoint, Trajectory
from rov_companion.trajectory.shapes import Circle, FigureEight, Hold, Line

__all__ = ["Circle", "FigureEight", "Hold", "Line", "ReferencePoint", "Trajectory"]
