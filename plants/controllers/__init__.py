"""Controllers that are not plants: the SerpenBot's PID-N-RFL goal controller with its learned
inverse kinematics (PID-Bayes, sections 6.2.4, 6.3.3; :mod:`plants.controllers.pid_rfl`), the
network cache (:mod:`plants.controllers.cache`) and the camera pose estimate
(:mod:`plants.controllers.pose`)."""

from .pid_rfl import ACTIONS, InverseNet, PIDNRFL, train_inverse, wrap_angle

__all__ = ["ACTIONS", "InverseNet", "PIDNRFL", "train_inverse", "wrap_angle"]
