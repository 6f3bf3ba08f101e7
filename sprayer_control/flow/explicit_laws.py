"""The explicit laws: the unconstrained GPC run as its equivalent filtered Smith predictor
with an anti-windup scheme (seed 002 §3.3), one strategy class per scheme.

A law is no QP: :class:`~sprayer_control.flow.gpc.GpcController` computes the law's
``Δu = K x`` with one dot product over the memories the law declares it reads, asks the law
for the input it wants (:meth:`ExplicitLaw.asked`), clips it to the bounds and tells the law
what was applied (:meth:`ExplicitLaw.clipped`). Like a QP solver, a law carries the S and the
bounds it was made for, so the controller's consistency checks and a bumpless switch between
QP solvers and explicit laws work the same way.
"""

import numpy as np


class ExplicitLaw:
    """One anti-windup scheme of the explicit law.

    reads_own_du: the law's memory of past increments holds the Δu it computed (unclipped),
    not the applied one. reads_modified_y: it reads the output-modified y (seed eq 3.26).
    free_running: it integrates its own, never clipped input (``GpcController.u_free``).
    """

    name = 'abstract'
    explicit = True
    OPTIONS = {}
    reads_own_du = False
    reads_modified_y = False
    free_running = False
    #: One dot product per step: nothing to stop, the budget is only recorded.
    time_budget_s = None

    def __init__(self, S, bounds):
        self.S = np.asarray(S, dtype=float)
        self.bounds = bounds

    def set_time_budget(self, seconds):
        self.time_budget_s = seconds

    def check(self, design, k):
        """Raise ValueError when the law cannot run ``design`` with gain ``k``."""

    def asked(self, ctrl, u_prev, du_law):
        """The input the law asks for, from the previous applied input and its Δu."""
        return u_prev + du_law

    def clipped(self, ctrl, u, u_asked):
        """Called with the applied (clipped) input ``u`` and the asked one."""


class PsfNone(ExplicitLaw):
    """No anti-windup: the controller integrates its own Δu, never clipped; the plant gets
    that u clipped. It winds up on the input's limits."""

    name = 'psf_none'
    reads_own_du = True
    free_running = True

    def asked(self, ctrl, u_prev, du_law):
        ctrl.u_free += du_law
        return ctrl.u_free


class PsfSat(ExplicitLaw):
    """Seed Alg 3: the memory holds the applied input, so it is the unconstrained GPC
    clipped; equal to the constrained GPC whenever Nu = 1."""

    name = 'psf_sat'


class PsfIncremental(ExplicitLaw):
    """Seed Alg 4: the memory holds the computed, unclipped Δu; ``u = sat(u(k-1) + Δu)``."""

    name = 'psf_incremental'
    reads_own_du = True


class PsfOutputMod(ExplicitLaw):
    """Seed Alg 5: as :class:`PsfSat`, and when the input is clipped the measurement kept in
    memory is replaced by the y* that would have asked for the applied input (seed eq 3.26):
    ``y* = y + (Δu_applied - Δu_computed) / K_y0``, in the filtered domain when T != 1."""

    name = 'psf_output_mod'
    reads_modified_y = True

    def check(self, design, k):
        if abs(k[design.n_du]) <= 1e-12 * float(np.max(np.abs(k))):
            raise ValueError('psf_output_mod needs a law that weighs y(k): its gain on y(k) '
                             'is 0, so no modified output can match a clipped input')

    def clipped(self, ctrl, u, u_asked):
        if u != u_asked:
            ctrl.modify_newest_output((u - u_asked) / ctrl.gain_on_y0)


#: The explicit laws in registry order. The PSF without anti-windup is in it for the
#: case studies; the node's choices leave it out (it winds up on the valve's limits).
LAWS = (PsfNone, PsfSat, PsfIncremental, PsfOutputMod)
