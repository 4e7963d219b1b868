"""Test FMU: a source of every type (``r = n``, ``i = n``, ``b = n odd``,
``s = "n<n>"`` after n steps) and a feedthrough of every type in one:
``*_out`` copy the ``*_in`` inputs within the step (declared dependencies)."""

from prosthesis_rig_fmi import RigSlave, Var


_T = (("r", "Real", 0.0), ("i", "Integer", 0), ("b", "Boolean", False),
      ("s", "String", ""))


class CosimTestTypes(RigSlave):
    MODEL_NAME = "CosimTestTypes"
    DESCRIPTION = "Typed source and feedthrough"
    VARIABLES = tuple(
        Var(f"{n}_src", "output", f"{t} source", type=t, start=s) for n, t, s in _T
    ) + tuple(
        Var(f"{n}_in", "input", f"{t} input", type=t, start=s) for n, t, s in _T
    ) + tuple(
        Var(f"{n}_out", "output", f"{t} copy of the input", type=t, start=s,
            depends_on=(f"{n}_in",)) for n, t, s in _T
    )

    def start(self):
        self.n = 0
        self._source()
        self.feedthrough()

    def _source(self):
        n = self.n
        self.r_src, self.i_src, self.b_src, self.s_src = float(n), n, n % 2 == 1, f"n{n}"

    def feedthrough(self):
        self.r_out, self.i_out = self.r_in, self.i_in
        self.b_out, self.s_out = self.b_in, self.s_in

    def step(self, t, h):
        self.n += 1
        self._source()
        self.feedthrough()
