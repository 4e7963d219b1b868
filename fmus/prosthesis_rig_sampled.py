"""Sample-and-hold in FMI 2.0 terms: the timing of the rig's sampled FMUs (controllers, sensors).

A helper module (no ``MODEL_NAME``): the build bundles it into every FMU.  The
timing below runs in ``prosthesis_rig_hot.SampledPaths`` (compiled with the
adapter's hot paths where a C compiler works).

A sampled FMU takes a sample at the instants t_j = t0 + j T (T = ``sample_period``,
an integer multiple of the communication step): its law is evaluated on the
inputs *at* t_j, the values a master sets while the FMU stands at t_j (before
``doStep(t_j, h)``), and the result is published at t_j + d (d = the
computation delay, 0 <= d <= T, a whole number of communication steps) and held
until the next publication.  At initialization the outputs are the sample of t0.

* d = 0: the outputs at a sample instant depend on the inputs at that instant,
  which is direct feedthrough, declared in ModelStructure (every output depends on
  every input).  The law is evaluated when an output is read after an input
  was set at t_j (``feedthrough``), and in ``doStep(t_j)`` if the inputs changed
  since; every evaluation at t_j starts from the law's memory as the previous
  sample left it, so a master may set and read as often as it likes.  A master
  that resolves feedthrough at communication points applies the value of t_j
  over [t_j, t_j+1); one that reads outputs only after ``doStep`` (libcosim's
  fixed-step algorithm) sees it at t_j+1: one step later.
* d > 0: ``doStep(t_j)`` evaluates on the inputs set before it; the outputs read
  after the step that ends at t_j + d show the value.  With d = T the voltage
  computed from the state at t_j acts over [t_j+1, t_j+2) in every master that
  gives the FMU its inputs of t_j (Jacobi stepping).

Gauss-Seidel hands an FMU that steps after its sources their values of t_j+1
before its ``doStep(t_j)``; an FMU downstream in a loop then samples one step
early, which cancels one step of d.  docs/timing.md tabulates each delay under
each algorithm.
"""

from typing import ClassVar

from prosthesis_rig_fmi import HOT_PATHS, RigSlave, kept_by

from prosthesis_rig_components.sampling import SampleSchedule

__all__ = ["SampledSlave"]


class SampledSlave(RigSlave):
    """A sampled FMU: the law's hooks below, the outputs it publishes in ``OUTPUTS``.

    The computation delay is the attribute ``computation_delay`` (a parameter of
    the FMU), 0 when the FMU has none.
    """

    #: The outputs a sample publishes, in the order :meth:`law` returns them.
    OUTPUTS: ClassVar[tuple[str, ...]] = ()

    # The timing's memory, kept by prosthesis_rig_hot.SampledPaths.
    _memory = kept_by("_sampling", "memory", "The law's memory before the first evaluation "
                      "at this instant (None: not evaluated at it yet)")
    _sampled = kept_by("_sampling", "sampled", "The inputs of the latest evaluation at this "
                       "instant")
    _pending = kept_by("_sampling", "pending", "The outputs the next publication shows")

    def configure(self) -> None:
        self.configure_law()
        self._sampling.use_schedule(
            SampleSchedule(self.sample_period, getattr(self, "computation_delay", 0.0)))

    def start(self) -> None:
        self._schedule.reset()
        self._memory = None
        self._sampled = None
        self._pending = ()
        self._sampling.sample_now()
        self._sampling.publish(self._pending)

    def _bind_hot_paths(self) -> None:
        """Hand ``feedthrough`` and ``step`` to the compiled timing
        (``prosthesis_rig_hot.SampledPaths``) as instance attributes, each unless
        a subclass overrides it; then the base's hot paths, which call ``step``."""
        sampling = HOT_PATHS.SampledPaths(self)
        self._sampling = sampling
        cls = type(self)
        for name, method in (("feedthrough", sampling.feedthrough), ("step", sampling.step)):
            if getattr(cls, name) is getattr(SampledSlave, name):
                setattr(self, name, method)
        super()._bind_hot_paths()

    # The class's own methods run the same timing (the instance attributes above skip
    # this level).
    def feedthrough(self) -> None:
        self._sampling.feedthrough()

    def step(self, t: float, h: float) -> None:
        self._sampling.step(t, h)

    # -- the law's hooks ----------------------------------------------------------
    def configure_law(self) -> None:
        """Build the law from the parameters."""

    def reset_law(self) -> None:
        """Reset the law's memory before the first sample."""

    def law(self) -> tuple:  # pragma: no cover - abstract
        """The values of ``OUTPUTS`` from the current inputs (advancing the law's memory)."""
        raise NotImplementedError

    def first_sample(self) -> tuple:
        """The values of ``OUTPUTS`` at t0 (default: :meth:`law`)."""
        return self.law()

    def law_state(self):
        """The law's memory, for :meth:`restore_law_state` (None: it has none)."""
        return None

    def restore_law_state(self, state) -> None:
        """Return the law to a memory :meth:`law_state` gave."""
