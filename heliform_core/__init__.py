"""heliform_core: the pure math and protocol logic that every heliform part shares.

Nothing in this package opens a socket, starts an event loop or reads the wall clock: time,
randomness and I/O are passed in by the callers (vehicle_sim, agent, gcs).

Conventions (written once, used everywhere):

* Inertial frame {0}: x north/forward, y east/right, z **down** (the paper's frame, NED-like).
* Body frame {B}: origin at the centre of mass, x forward, y right, z down.
* Attitude: ZYX Euler angles (psi yaw, theta pitch, phi roll), rad; quaternions [w, x, y, z].
* State vector (12,): ``[x, y, z, vx, vy, vz, phi, theta, psi, wx, wy, wz]``: CoM position [m; {0}],
  CoM velocity [m/s; {0}], Euler angles [rad], body angular rates [rad/s; {B}] (paper Eq. 9).
* Input vector (4,): ``u = [T, M_phi, M_theta, T_T]``: main-rotor thrust [N], roll and pitch moments
  [N m], tail-rotor thrust [N] (paper Eq. 8).
* The control point p is d metres above the CoM: ``p = c + R_0B @ [0, 0, -d]``.
"""
