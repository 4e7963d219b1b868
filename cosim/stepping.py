"""The co-simulation loop: initialization exchange and fixed-step stepping.

Time is ``start + n * h`` from the integer step index ``n``: never
accumulated.  The stepping order is the plan's (see :mod:`cosim.plan` for the
Gauss-Seidel and Jacobi rules and the direct-feedthrough refresh).

Speed: the Real exchange is precomputed per instance into ctypes arrays of
value references and numpy index/factor/offset arrays.  Every connected Real
output of an instance occupies a contiguous block of one flat numpy buffer,
and ``fmi2GetReal`` writes straight into it; inputs are gathered with
``numpy.take``, scaled only if a connection has a transformation, and passed
to ``fmi2SetReal``.  fmpy's raw ctypes functions are called directly, so a
step makes no dict lookups and creates no objects beyond what ctypes does.

Failures: a status above warning raises :class:`~cosim.errors.StepError`
with the instance, the time and the status.  ``fmi2Discard`` from
``fmi2DoStep``: if the FMU can get and set its state (the state is saved
before each step) and is not terminated, it is rolled back and the step is
redone as two half steps, recursively up to :data:`MAX_HALVINGS` times;
otherwise the run stops cleanly with a StepError.  The caller keeps the rows
written so far.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, byref, c_double, c_int, c_uint

import numpy as np
from fmpy.fmi2 import fmi2FMUstate

from .errors import CosimError, StepError

__all__ = ["Runner", "MAX_HALVINGS", "MAX_INIT_ITERATIONS"]

#: Retries of a discarded step by halving (2**MAX_HALVINGS sub-steps at most).
MAX_HALVINGS = 4
#: Fixed-point iterations of an initialization loop.
MAX_INIT_ITERATIONS = 100
_INIT_TOL = 1e-12


class _Port:
    """The exchange of one instance, precomputed."""

    def __init__(self, inst, ex, buf, other_buf, save_state):
        f = inst.fmu._functions
        self.name = inst.name
        self.inst = inst
        self.c = inst.fmu.component
        self._set_real = f["fmi2SetReal"]
        self._get_real = f["fmi2GetReal"]
        self._do_step = f["fmi2DoStep"]
        self.buf = buf
        n_in, n_out = len(ex.in_vrs), len(ex.out_vrs)
        self.n_in, self.n_out = n_in, n_out
        self.in_vr = (c_uint * max(n_in, 1))(*ex.in_vrs)
        self.in_idx = np.array(ex.in_slots, dtype=np.intp)
        self.in_f = np.array(ex.in_factor, dtype=float)
        self.in_o = np.array(ex.in_offset, dtype=float)
        self.affine = bool(np.any(self.in_f != 1.0) or np.any(self.in_o))
        self.in_val = np.zeros(max(n_in, 1))
        self.in_ptr = self.in_val.ctypes.data_as(POINTER(c_double))
        self.out_vr = (c_uint * max(n_out, 1))(*ex.out_vrs)
        self.out_ptr = ctypes.cast(buf.ctypes.data + 8 * ex.out_start,
                                   POINTER(c_double))
        self.other_in = ex.other_in
        self.other_out = ex.other_out
        self.other_buf = other_buf
        self.save_state = save_state
        self.state = fmi2FMUstate() if save_state else None

    def set_inputs(self, t):
        """Set the instance's inputs from the buffer."""
        if self.n_in:
            np.take(self.buf, self.in_idx, out=self.in_val)
            if self.affine:
                self.in_val *= self.in_f
                self.in_val += self.in_o
            st = self._set_real(self.c, self.in_vr, self.n_in, self.in_ptr)
            if st > 1:
                self._fail("fmi2SetReal", t, st)
        if self.other_in:
            self._set_other(t)

    def get_outputs(self, t):
        """Get the instance's connected outputs into the buffer."""
        if self.n_out:
            st = self._get_real(self.c, self.out_vr, self.n_out, self.out_ptr)
            if st > 1:
                self._fail("fmi2GetReal", t, st)
        if self.other_out:
            for var, vr, typ in self.other_out:
                v = self.inst.get(typ, [vr], t)[0]
                self.other_buf[(self.name, var)] = (
                    v.decode("utf-8") if isinstance(v, bytes) else v)

    def do_step(self, t, h):
        """fmi2DoStep, with rollback and halving on discard if possible."""
        if self.save_state:
            self._get_state(t)
        st = self._do_step(self.c, t, h, 1)
        if st <= 1:
            return
        if st == 2 and self.save_state and not self.inst.terminated():
            self._retry(t, h, 1)
            return
        self._fail("fmi2DoStep", t, st)

    def _retry(self, t, h, depth):
        self._set_state(t)
        half = h / 2
        for k in range(2):
            tk = t + k * half
            self._get_state(tk)
            st = self._do_step(self.c, tk, half, 1)
            if st == 2 and depth < MAX_HALVINGS and (
                    not self.inst.terminated()):
                self._retry(tk, half, depth + 1)
            elif st > 1:
                self._fail("fmi2DoStep", tk, st)

    def _get_state(self, t):
        st = self.inst.fmu._functions["fmi2GetFMUstate"](self.c,
                                                         byref(self.state))
        if st > 1:
            self._fail("fmi2GetFMUstate", t, st)

    def _set_state(self, t):
        st = self.inst.fmu._functions["fmi2SetFMUstate"](self.c, self.state)
        if st > 1:
            self._fail("fmi2SetFMUstate", t, st)

    def _set_other(self, t):
        for lk in self.other_in:
            v = self.other_buf.get((lk.source, lk.source_variable))
            if v is None:
                continue
            if lk.mapping:
                v = lk.mapping.get(v, v)
            self.inst.set_values([_Value(lk.target_vr, lk.type, v)], t)

    def _fail(self, function, t, status):
        raise StepError(self.name, t, status, function,
                        self.inst.last_message)


class _Value:
    __slots__ = ("valueReference", "type", "value")

    def __init__(self, vr, type_, value):
        self.valueReference, self.type, self.value = vr, type_, value


class _Recorder:
    """Reads the recorded columns of all instances in one batch each."""

    def __init__(self, instances, columns):
        self.columns = columns
        self.groups = []  # (function, component, vr array, n, value array)
        self.slow = []
        order = {}
        for i, col in enumerate(columns):
            order.setdefault((col.instance, col.type), []).append(i)
        self.n = len(columns)
        for (name, typ), idx in order.items():
            inst = instances[name]
            vrs = [columns[i].valueReference for i in idx]
            if typ in ("Real", "Integer", "Boolean"):
                ct = {"Real": c_double, "Integer": c_int,
                      "Boolean": c_int}[typ]
                self.groups.append((inst.fmu._functions[f"fmi2Get{typ}"],
                                    inst, (c_uint * len(vrs))(*vrs),
                                    len(vrs), (ct * len(vrs))(), idx,
                                    typ == "Boolean"))
            else:
                self.slow.append((inst, typ, vrs, idx))

    def read(self, t):
        """The current values, in column order."""
        row = [None] * self.n
        for fn, inst, vr, n, val, idx, is_bool in self.groups:
            st = fn(inst.fmu.component, vr, n, val)
            if st > 1:
                raise StepError(inst.name, t, st, "fmi2Get", inst.last_message)
            vals = list(val)
            for i, v in zip(idx, vals):
                row[i] = bool(v) if is_bool else v
        for inst, typ, vrs, idx in self.slow:
            for i, v in zip(idx, inst.get(typ, vrs, t)):
                row[i] = v.decode("utf-8") if isinstance(v, bytes) else v
        return row


class Runner:
    """Runs a plan on instantiated FMUs.

    Parameters
    ----------
    plan : Plan
    instances : dict
        Instance name -> :class:`~cosim.instances.Instance` (instantiated).
    columns : list of Column
        What to record.
    """

    def __init__(self, plan, instances, columns):
        self.plan = plan
        self.instances = instances
        self.buf = np.zeros(max(len(plan.slots), 1))
        self.other = {}
        self.ports = {}
        self.recorder = _Recorder(instances, columns)
        self.time = None
        self.steps = 0

    def initialize(self, start, stop):
        """The FMI 2.0 initialization sequence and the initial exchange."""
        plan = self.plan
        by_phase = {}
        for a in plan.assignments:
            by_phase.setdefault((a.instance, a.phase), []).append(a)
        for name in plan.instances:
            inst = self.instances[name]
            inst.setup_experiment(start, stop)
            inst.set_values(by_phase.get((name, "instantiated"), []), start)
        for name in plan.instances:
            self.instances[name].enter_initialization_mode(start)
            self.instances[name].set_values(
                by_phase.get((name, "initialization"), []), start)
        self._make_ports()
        for group in plan.init_groups:
            self._init_group(group, start)
        for name in plan.instances:
            self.instances[name].exit_initialization_mode(start)
        self._refresh_all(start)
        self.time = start

    def _make_ports(self):
        for name in self.plan.instances:
            inst = self.instances[name]
            itf_state = bool(inst.md.coSimulation.canGetAndSetFMUstate)
            self.ports[name] = _Port(inst, self.plan.exchanges[name],
                                     self.buf, self.other, itf_state)
        self._order = [self.ports[n] for n in self.plan.order]
        self._refresh = {n: [self.ports[m] for m in self.plan.refresh[n]]
                         for n in self.plan.instances}
        self._gs = [(self._refresh[n], self.ports[n])
                    for n in self.plan.order]
        self._ft = [self.ports[n] for n in self.plan.feedthrough_order]

    def _init_group(self, group, t):
        ports = [self.ports[n] for n in group]
        if len(group) == 1 and group[0] not in self._self_loops():
            ports[0].set_inputs(t)
            ports[0].get_outputs(t)
            return
        for _ in range(MAX_INIT_ITERATIONS):
            before = self.buf.copy()
            for p in ports:
                p.set_inputs(t)
                p.get_outputs(t)
            if np.allclose(self.buf, before, rtol=_INIT_TOL, atol=_INIT_TOL):
                return
        raise CosimError(f"initialization of the loop {', '.join(group)} did "
                         f"not converge in {MAX_INIT_ITERATIONS} iterations")

    def _self_loops(self):
        return {lk.source for lk in self.plan.links if lk.source == lk.target}

    def _refresh_all(self, t):
        for p in self.plan.order:
            port = self.ports[p]
            for r in self._refresh[p]:
                r.set_inputs(t)
                r.get_outputs(t)
            port.set_inputs(t)
            port.get_outputs(t)

    def record(self, t):
        """The recorded values now."""
        return self.recorder.read(t)

    def step(self, t, h):
        """One macro step from `t` to `t + h`."""
        if self.plan.algorithm == "jacobi":
            for p in self._ft:
                p.set_inputs(t)
                p.get_outputs(t)
            for p in self._order:
                p.set_inputs(t)
            for p in self._order:
                p.do_step(t, h)
            for p in self._order:
                p.get_outputs(t + h)
        else:
            for refresh, p in self._gs:
                for r in refresh:
                    r.set_inputs(t)
                    r.get_outputs(t)
                p.set_inputs(t)
                p.do_step(t, h)
                p.get_outputs(t + h)

    def run(self, start, h, n_steps, on_row, every=1, progress=None,
            pace=None):
        """Step ``n_steps`` times; call ``on_row(t, values)`` every `every`.

        The first row (after initialization) is written by the caller.
        ``progress(n, n_steps)`` and ``pace(t)`` are optional callables.
        """
        step = self.step
        for n in range(n_steps):
            t = start + n * h
            step(t, h)
            self.steps = n + 1
            self.time = start + (n + 1) * h
            if (n + 1) % every == 0:
                on_row(self.time, self.recorder.read(self.time))
            if progress is not None:
                progress(n + 1, n_steps)
            if pace is not None:
                pace(self.time)
