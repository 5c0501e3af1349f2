"""The exception tree of softmj: one root, one subclass per kind of input a layer refuses.

The FE core raises Mesh-, Material-, Constraint-, Contact- and SolverError; the MuJoCo
coupling CouplingError; the scene loader SceneError, which wraps the others with the file
and key they came from.
"""


class SoftMJError(Exception):
    """Root of every error softmj raises on purpose."""


class MeshError(SoftMJError, ValueError):
    """A mesh is malformed: bad shapes, indices, NaN, degenerate or inverted elements."""


class MaterialError(SoftMJError, ValueError):
    """A material or rheology parameter is out of range."""


class ConstraintError(SoftMJError, ValueError):
    """A constraint names an unknown node or component, or conflicts with another."""


class SolverError(SoftMJError, RuntimeError):
    """The integrator cannot proceed: bad dt, singular system, unknown integrator name."""


class DivergenceError(SolverError):
    """The state stopped being finite or blew up; names the body, step and quantity."""


class ContactSolveError(SolverError):
    """The contact solve of a step missed its tolerance, also after its retry; names the
    body, step, time, residual, tolerance and contact count (softmj.core.contact_contract)."""


class ContactError(SoftMJError, ValueError):
    """Contact input the FE core refuses: a contact set, an obstacle, a shape, a body's
    placement in the world, or a contact-solver option is malformed or out of range."""


class CouplingError(SoftMJError, ValueError):
    """The MuJoCo coupling was given an unknown name or an inconsistent setup."""


class SceneError(SoftMJError, ValueError):
    """A scene file is invalid; names the file and the key."""
