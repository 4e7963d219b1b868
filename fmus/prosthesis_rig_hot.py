"""The adapter base's hot paths: the get and set of each FMI type and doStep,
and the sample-and-hold timing of the sampled FMUs (:class:`SampledPaths`).

A helper module (no ``MODEL_NAME``), bundled into every FMU.  Each
``prosthesis_rig_fmi.RigSlave`` makes one :class:`HotPaths` of itself and
hands its bound methods to pythonfmu.  ``cosim build`` compiles this module
with mypyc (as ``prosthesis_rig_hot_compiled``) where a C compiler works; the
adapter base loads the compiled copy only when it was compiled from this very
source for the running Python, and this source otherwise
(``prosthesis_rig_fmi.hot_paths_module``).  Both run the same statements but
for three loops the compiled copy runs in place of a call (see :data:`COMPILED`),
which store and add the same values in the same order: they give the same
results bit for bit.

The variables stay where the rest of the adapter base keeps them: in the
slave's attributes, read and written here through the slave's ``__dict__``.
The base's bookkeeping that every call reads (the mode, the time reached, the
end limit, the dirty flags) lives here, as typed attributes of
:class:`HotPaths` (``mode``, ``time``, ...), and the slave's ``_mode``,
``_time``, ... are properties onto them; likewise the sampled timing's memory
in :class:`SampledPaths`.  Only the common case runs here; every unusual one
(a set refused, a lazy hook to run, a step refused, a model error, a
non-finite value) is handed to the slave's own methods, which check and
report it as they always do.
"""

from __future__ import annotations

import math
from typing import Any, Final

#: What setting a variable implies, per value reference (bit flags).
SETS_INPUT: Final = 1        # an input of an FMU with direct feedthrough
SETS_TUNABLE: Final = 2      # a tunable parameter
SETS_FIXED: Final = 4        # a fixed parameter: only before exitInitializationMode
#: Modes in which a fixed parameter may be set (FMI 2.0: before fmi2ExitInitializationMode).
FIXED_SETTABLE: Final = ("instantiated", "initialization")
#: How far a communication point may be from the end of the last step and still pass here.
TIME_SLACK: Final = 1e-12
#: ``math.isfinite``, bound once (compiled, ``math.isfinite`` is a name looked up per call).
_IS_FINITE: Final = math.isfinite
#: Value-reference tuples whose reader and set plan a slave keeps by identity (the
#: lean runtime hands out one tuple object per list it is asked for again).
RECENT: Final = 8


def _probe() -> None:
    """A function whose type tells whether this module runs compiled (see :data:`COMPILED`)."""


#: True in the copy mypyc compiled (its functions carry no Python code object).  The
#: compiled copy writes a set's values and a sample's outputs into the slave's
#: ``__dict__``, and adds up the finiteness sum of a step, in loops of one C call
#: per value; interpreted, one call of the slave's generated unpacking statement,
#: ``dict.update`` and ``sum`` are faster.  Both store the same objects under the
#: same names and add the same floats in the same order.
COMPILED: Final = not hasattr(_probe, "__code__")


class HotPaths:
    """The hot FMI methods of one slave (see the module docstring).

    Parameters
    ----------
    slave : RigSlave
        The slave; its ``__dict__``, reader and set-plan caches are used as they are.
    real_io : callable or None
        Reader of every Real input and output from the ``__dict__`` (None: there are none).
    """

    def __init__(self, slave: Any, real_io: Any) -> None:
        self.slave = slave
        self.values: dict[str, Any] = slave.__dict__
        self.readers: dict[Any, Any] = slave._readers
        self.set_plans: dict[Any, Any] = slave._set_plans
        self.real_io = real_io
        self.io_names: tuple = tuple(slave._real_inputs + slave._real_outputs)
        self.output_names: tuple = tuple(slave._real_outputs)
        # False while every Real value stored by a set since the last check of the
        # inputs was finite (compiled; interpreted, a step checks the inputs always)
        self.inputs_suspect: bool = True
        self.step = slave.step
        self.feedthrough = slave.feedthrough
        self.feedthrough_vrs = slave._feedthrough_vrs
        # the base's bookkeeping (the slave's _mode, _time, _end_limit, _dirty_*)
        self.mode: str = "instantiated"   # instantiated | initialization | stepping | failed
        self.time: float = 0.0            # the communication point reached
        self.end_limit: float = math.inf  # no doStep may end after this time
        self.dirty_init: bool = True      # something was set since start() ran in init mode
        self.dirty_inputs: bool = False   # an input was set since feedthrough() ran
        self.dirty_tunables: bool = False  # a tunable parameter was set since the last step
        # the last RECENT tuples of value references asked for, with their reader
        # and their set plan (None until one was made); filled round robin
        self.recent_vrs: list = [None] * RECENT
        self.recent_readers: list = [None] * RECENT
        self.recent_plans: list = [None] * RECENT
        self.next_recent = 0

    def _recent(self, vrs: Any) -> int:
        """The slot of the tuple `vrs` itself among the recent ones (a new slot if
        it is not there; -1 for anything but a tuple, which may change in place)."""
        if type(vrs) is not tuple:
            return -1
        recent = self.recent_vrs
        for i in range(RECENT):
            if recent[i] is vrs:
                return i
        i = self.next_recent
        self.next_recent = (i + 1) % RECENT
        recent[i] = vrs
        self.recent_readers[i] = None
        self.recent_plans[i] = None
        return i

    # -- gets -------------------------------------------------------------------
    def _read(self, vrs: Any) -> tuple:
        """The values of `vrs` as a tuple: the slave's reader of them, or, for one
        variable, its name (``slave._new_reader``), looked up here."""
        reader = self._reader(vrs)
        values = self.values
        if type(reader) is str:
            return (values[reader],)
        return reader(values)

    def _reader(self, vrs: Any) -> Any:
        if self.dirty_init or self.dirty_inputs:
            if self.mode == "stepping":
                self.refresh_feedthrough(vrs)
            else:
                self.slave._refresh(vrs)
        return self._kept(vrs, False)

    def refresh_feedthrough(self, vrs: Any) -> None:
        """``feedthrough()`` if an input was set since it ran and `vrs` holds an output
        that depends on one (stepping mode); a failure goes to the slave's
        ``_feedthrough_raised``."""
        if not self.dirty_inputs or self.feedthrough_vrs.isdisjoint(vrs):
            return
        self.dirty_inputs = False
        raised: BaseException | None = None
        try:
            self.feedthrough()
        except Exception as error:  # noqa: BLE001 - any model error, judged by the slave
            raised = error
        if raised is not None:  # outside the handler on purpose (see RigSlave._guarded)
            self.slave._feedthrough_raised(raised)

    def get_real(self, vrs: Any) -> Any:
        """The values of `vrs` as they are stored (Reals; Booleans are stored as bool).

        A tuple for the lean runtime (``fmus/runtime``), which passes `vrs` as a
        tuple and reads a tuple back; a list for pythonfmu's binary, which passes
        a list and reads the result with ``PyList_GetItem``.
        """
        read = self._read(vrs)
        return read if type(vrs) is tuple else list(read)

    def get_integer(self, vrs: Any) -> list:
        return [int(value) for value in self._read(vrs)]

    def get_string(self, vrs: Any) -> list:
        return [str(value) for value in self._read(vrs)]

    # -- sets -------------------------------------------------------------------
    def set(self, vrs: Any, new_values: Any) -> None:
        """Store `new_values` under `vrs` and mark what that implies (lazy hooks)."""
        plan = self._kept(vrs, True)
        flags: int = plan[0]
        values = self.values
        if flags & SETS_FIXED and self.mode not in FIXED_SETTABLE:
            self.slave._refuse_fixed(vrs)
            return
        names: tuple = plan[2]
        if COMPILED and type(new_values) is list and len(new_values) == len(names):
            given: list = new_values
            finite = True
            for i in range(len(names)):
                value = given[i]
                values[names[i]] = value
                if isinstance(value, float):
                    number: float = value
                    finite = finite and number - number == 0.0   # False for NaN, +-inf
                elif not isinstance(value, (int, str)):
                    finite = False   # another kind of number: the step checks the inputs
            if not finite:
                self.inputs_suspect = True
        else:
            plan[1](values, new_values)
            self.inputs_suspect = True
        if self.mode != "stepping":
            self.dirty_init = True
        elif not flags:
            return   # the inputs of an FMU without feedthrough, every step
        elif flags & SETS_TUNABLE:
            self.dirty_tunables = True
        if flags & SETS_INPUT:
            self.dirty_inputs = True

    def _kept(self, vrs: Any, plan: bool) -> Any:
        """The slave's reader of `vrs` (or, `plan`, its set plan of them), made on
        first use; found by the tuple's identity first, then in the slave's cache."""
        kept = self.recent_plans if plan else self.recent_readers
        slot = self._recent(vrs)
        if slot >= 0:
            found = kept[slot]
            if found is not None:
                return found
        key = tuple(vrs)
        found = (self.set_plans if plan else self.readers).get(key)
        if found is None:
            found = self.slave._new_set_plan(key) if plan else self.slave._new_reader(key)
        if slot >= 0:
            kept[slot] = found
        return found

    # -- doStep -----------------------------------------------------------------
    def do_step(self, current_time: float, step_size: float) -> bool:
        """Advance one communication step; False (fmi2Discard, terminated) on failure.

        ``step()``, then one finiteness check of every Real input and output
        (one sum; of the outputs only while every value set since the inputs
        were last checked was finite, see ``inputs_suspect``).  A step in any
        other mode, from another time, of a non-positive size, past the stop
        time or after a tunable parameter changed goes through the slave's
        ``_step_preconditions`` first.
        """
        slave = self.slave
        if self.mode != "stepping":
            return bool(slave._refuse_step())
        offset = current_time - self.time
        if not (-TIME_SLACK <= offset <= TIME_SLACK and step_size > 0.0
                and current_time + step_size <= self.end_limit) \
                or self.dirty_tunables:
            if not slave._step_preconditions(current_time, step_size):
                return False
        raised: BaseException | None = None
        try:
            self.step(current_time, step_size)
        except Exception as error:  # noqa: BLE001 - any model error, judged by the slave
            raised = error
        if raised is not None:  # outside the handler on purpose (see RigSlave._guarded)
            return bool(slave._step_raised(current_time, step_size, raised))
        self.time = current_time + step_size
        self.dirty_inputs = False
        if self.inputs_suspect or not COMPILED:
            if self._io_finite(self.values):
                self.inputs_suspect = False
                return True
        elif self._finite(self.values, self.output_names):
            return True
        return bool(slave._reject_step(current_time, current_time + step_size, None))

    def _io_finite(self, values: dict[str, Any]) -> bool:
        """Whether the sum of every Real input and output is finite (one NaN or infinity
        makes it not).  Compiled, the sum is added up here, value by value in the
        order ``sum()`` takes them, so the answer is the same."""
        if self.real_io is None:
            return True
        if not COMPILED:
            return bool(_IS_FINITE(sum(self.real_io(values))))
        return self._finite(values, self.io_names)

    def _finite(self, values: dict[str, Any], names: tuple) -> bool:
        """Whether the sum of the values of `names` is finite (compiled only)."""
        total = 0.0
        for i in range(len(names)):
            value: float = values[names[i]]
            total += value
        return total - total == 0.0


class SampledPaths:
    """The sample-and-hold timing of one sampled slave (``prosthesis_rig_sampled``).

    ``feedthrough`` and ``step`` of ``prosthesis_rig_sampled.SampledSlave``, run
    here so that the compiled copy covers them (a sampled FMU with no delay
    evaluates its law on every read after a set).  The law's hooks (``law``,
    ``law_state``, ...) and the sample schedule stay the slave's; the timing's
    memory is kept here (``memory``, ``sampled``, ``pending``: the slave's
    ``_memory``, ``_sampled`` and ``_pending`` are properties onto them).  A
    schedule is installed through :meth:`use_schedule`, which keeps whether it
    publishes at the sample instant.
    """

    def __init__(self, slave: Any) -> None:
        self.slave = slave
        self.values: dict[str, Any] = slave.__dict__
        self.outputs: tuple = tuple(slave.OUTPUTS)
        self.read_inputs = slave._read_real_inputs
        self.schedule: Any = None   # the slave's SampleSchedule (use_schedule)
        # its counter's methods, bound once: a call skips the lookup by name
        self.at_sample: Any = None
        self.at_start: Any = None
        self.advance_count: Any = None
        self.immediate = False      # the schedule's, kept here: read on every sample
        self.memory: Any = None     # the law's memory before the first evaluation at this instant
        self.sampled: Any = None    # the inputs of the latest evaluation at this instant
        self.pending: Any = ()      # the outputs the next publication shows

    def use_schedule(self, schedule: Any) -> None:
        """Make `schedule` (a ``SampleSchedule``) the slave's ``_schedule``; its
        compiled counter (``kernels.SampleCounter``) is asked on every step."""
        self.values["_schedule"] = schedule
        self.schedule = schedule
        counter = schedule.counter
        self.at_sample = counter.at_sample
        self.at_start = counter.at_start
        self.advance_count = counter.advance
        self.immediate = bool(schedule.immediate)

    def feedthrough(self) -> None:
        """At a sample instant with no delay: the law on the inputs just set."""
        if self.immediate and self.at_sample():
            self.sample_now()

    def step(self, t: float, h: float) -> None:
        """The sample of this instant made final; the latest published when its delay ends."""
        if self.at_sample():
            self.sample_now()
            self.memory = None          # the evaluation of t_j is final
        published: int = self.advance_count(h)
        if published < 0:   # not the fixed step: the schedule judges it (and may raise)
            published = 1 if self.schedule.advance(h) else 0
        if published:
            self.publish(self.pending)

    def sample_now(self) -> None:
        """Evaluate the law at the current sample instant on the current inputs.

        Every evaluation at one instant starts from the law's memory as the
        previous sample left it; the same inputs twice evaluate once.
        """
        values = self.values
        slave = self.slave
        inputs = self.read_inputs(values)
        memory = self.memory
        if memory is not None and inputs == self.sampled:
            return   # evaluated at this instant on these inputs (at t0 there is no memory)
        at_start: bool = self.at_start()   # the law's hooks do not move the schedule
        if at_start:
            slave.reset_law()
        elif memory is None:
            self.memory = slave.law_state()
        else:
            slave.restore_law_state(memory)
        self.sampled = inputs
        pending = slave.first_sample() if at_start else slave.law()
        self.pending = pending
        if self.immediate:
            self.publish(pending)

    def publish(self, outputs: Any) -> None:
        """Show `outputs` (in the order of the slave's ``OUTPUTS``) as the outputs."""
        names = self.outputs
        if COMPILED and type(outputs) is tuple and len(outputs) == len(names):
            given: tuple = outputs
            values = self.values
            for i in range(len(names)):
                values[names[i]] = given[i]
        else:
            self.values.update(zip(names, outputs))
