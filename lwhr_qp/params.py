"""Paper constants, each with its source.

Paper: Yoo & Oh, "Control for balance of Legged-Wheel Hybrid Robot (LWHR) by
regulating ground reaction force with kinematic coupling".  Numbers come from
Fig. 4 (geometry, masses, inertias), Table I (kinematics) and eq. (33) (gains).
Every value the paper does not give is marked ``CHOICE`` and is documented in
``models/lwhr/README.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

GRAVITY_MPS2 = 9.81  # CHOICE: MuJoCo's default |g| is 9.81; Pinocchio is set to match.

# --- Fig. 4: geometry (m) ---------------------------------------------------
H_B = 0.4  # body height
W_B = 0.6  # body width (hip spacing)
L = 0.5  # thigh and shank length
R = 0.15  # wheel radius
BODY_DEPTH = 0.3  # CHOICE: body box depth along x (paper silent; visual/collision only)
WHEEL_WIDTH = 0.04  # CHOICE: wheel (ring) width along its axis

# --- Fig. 4: masses (kg) and inertias (kg m^2) --------------------------------
M_B = 15.0
M_L = 1.5  # each thigh and each shank
M_W = 1.5  # each wheel
M_HIP = 1e-6  # CHOICE: paper gives no hip-roll body mass; see models/lwhr/README.md
I_HIP = 1e-9  # CHOICE: its (isotropic) inertia
I_B = (0.65, 0.5, 0.25)  # diag, body frame
# Fig. 4 gives I_l = diag(0.000938, 0.0121, 0.0121) with x along the link (DH x).
# Our link frames have z along the link, so the axial value goes to zz.
I_L_AXIAL = 0.000938
I_L_TRANSVERSE = 0.0121
# Fig. 4 gives I_w = diag(0.0004, 0.0004, 0.03375), z the wheel axis.  The
# transverse values violate A + B >= C (docs/PAPER_NOTES.md, erratum 3).  CHOICE: keep the axial
# value m_w R^2 (a ring) and use the transverse inertia of a ring of width
# WHEEL_WIDTH: m R^2 / 2 + m w^2 / 12.
I_W_AXIAL = 0.03375
I_W_TRANSVERSE = M_W * R**2 / 2.0 + M_W * WHEEL_WIDTH**2 / 12.0

# --- Table I (decoded in docs/PAPER_NOTES.md) ----------------------------------
# sgn(1) = -1: leg 1 is the right leg (y < 0).
LEG_SIGN = {"right": -1.0, "left": +1.0}
HIP_OFFSET_IN_BASE = {side: (0.0, s * W_B / 2.0, -H_B / 2.0) for side, s in LEG_SIGN.items()}

SIDES = ("right", "left")
JOINT_KINDS = ("hip_roll", "hip_pitch", "knee", "wheel")
JOINT_NAMES = tuple(f"{s}_{j}" for s in SIDES for j in JOINT_KINDS)  # fixed, public order
LINK_KINDS = ("hip", "thigh", "shank", "wheel")

# --- CHOICE: joint ranges (rad) and motor torque limits (N m) -----------------
JOINT_RANGE_RAD = {
    "hip_roll": (-0.5, 0.5),
    "hip_pitch": (-1.6, 1.6),
    "knee": (-2.6, 0.0),
    "wheel": None,  # continuous
}
TORQUE_LIMIT_NM = {"hip_roll": 80.0, "hip_pitch": 120.0, "knee": 120.0, "wheel": 40.0}

# CHOICE: nominal (home) posture per leg: (roll, pitch, knee, wheel).  The knee angle puts the
# CoM within about 1 mm of the axle, so the robot starts statically balanced (with (0, 0.5, -1.0)
# the CoM is 3 cm behind the axle: docs/PAPER_NOTES.md, "Home posture").
HOME_LEG_Q = (0.0, 0.5, -0.92, 0.0)


def home_wheel_centre_depth() -> float:
    """Depth of the wheel centre below the base origin at the home posture (m)."""
    _, pitch, knee, _ = HOME_LEG_Q
    return H_B / 2.0 + L * math.cos(pitch) + L * math.cos(pitch + knee)


HOME_BASE_HEIGHT = home_wheel_centre_depth() + R  # base z on flat ground (1.2453 m)


# --- eq. (33) gains and Sec. IV-B forward command ------------------------------
@dataclass(frozen=True)
class Gains:
    """Controller gains.  Defaults are eq. (33) and Sec. IV-B as printed."""

    kp_z: float = 100.0  # eq. (33) K_P,z
    kd_z: float = 50.0  # eq. (33) K_D,z
    kp_o: tuple[float, float, float] = (30.0, 30.0, 30.0)  # eq. (33) K_P,o
    kd_o: tuple[float, float, float] = (10.0, 10.0, 10.0)  # eq. (33) K_D,o
    kp_i: tuple[float, float, float] = (500.0, 0.0, 0.0)  # eq. (33) K_P,i
    kd_i: tuple[float, float, float] = (30.0, 0.0, 0.0)  # eq. (33) K_D,i
    kd_x: float = 10.0  # Sec. IV-B k_D,x
    accel_feedback: float = 1.0  # Sec. IV-B: the "- a" term, literally (N per m/s^2)
    accel_filter_hz: float = 10.0  # CHOICE: low-pass on the CoM x-acceleration estimate

    def __post_init__(self):
        f = self.accel_filter_hz  # 0 would freeze the estimate (the Sec. IV-B "- a" term never updates)
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not (math.isfinite(f) and f > 0):
            from .errors import InvalidInputError

            raise InvalidInputError(f"gain 'accel_filter_hz' = {f!r}: must be a finite cut-off > 0 Hz")


PAPER_GAINS = Gains()
