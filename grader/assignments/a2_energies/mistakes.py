"""The catalogued mistakes of assignment 2 (energies, the format: ``checks.mistakes``).

Registered by ``checks.mistakes`` from this folder.
"""
from __future__ import annotations

from checks.mistakes import Mistake, _negate_entries, _set_entries


CATALOGUE = (
    Mistake("a2.missing_half", "K", lambda right, S: 2 * right,
            "K is twice the kinetic energy: each body contributes one half of mass times speed squared"),
    Mistake("a2.missing_frame_inertia", "K", lambda right, S: right - S.J_f * S.theta_d**2 / 2,
            "the kinetic energy of the frame is missing"),
    Mistake("a2.spin_relative_to_frame", "K",
            lambda right, S: right - S.J_b * S.theta_d * S.psi_d - S.J_b * S.theta_d**2 / 2,
            "the ball's spin energy uses its angle relative to the frame; its absolute angular velocity is needed"),
    Mistake("a2.cross_term_sign", "M", lambda right, S: _negate_entries(right, [(0, 1), (1, 0)]),
            "the coupling of theta and s has the wrong sign: check the sign of the theta_d s_d cross term in |r_dot|^2"),
    Mistake("a2.half_mass_matrix", "M", lambda right, S: right / 2,
            "every entry is half as large as it should be: K = 1/2 q_dot^T M q_dot"),
    Mistake("a2.missing_spin_coupling", "M", lambda right, S: _set_entries(right, [(0, 3), (3, 0)], lambda e: 0),
            "theta and psi are not coupled: the ball's absolute angular velocity involves both"),
    Mistake("a2.potential_sign", "U", lambda right, S: -right,
            "U has the wrong sign: gravity points along -y, so U grows with height"),
    Mistake("a2.missing_rotation_in_G", "G", lambda right, S: right.subs(S.theta, 0),
            "G does not depend on theta: the height of the ball depends on how far the frame has turned"),
)
