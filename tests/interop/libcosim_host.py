"""Run one SSP archive in libcosim (OSP, through libcosimpy) in its own process.

usage: python libcosim_host.py ARCHIVE STOP_TIME OUT.npz

libcosim reads the archive itself (components, connections, component-level
ParameterBindings, the OSP step-size annotation) and steps it with its
fixed-step algorithm.  After every step the host reads every Real output of
every component; at the end it reads every Real parameter back.  OUT.npz
holds ``time`` (s, after each step), one array per ``instance.variable``
output and, under ``param:instance.variable``, each parameter's value.
"""

import sys

import numpy as np
from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver


def _real_variables(execution, slave, causality):
    return [(v.name.decode(), v.reference) for v in execution.slave_variables(slave)
            if v.type == CosimVariableType.REAL.value and v.causality == causality.value]


def main(archive, stop_time, out):
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(archive)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    slaves = {s.name.decode(): s.index for s in execution.slave_infos()}
    outputs = {n: _real_variables(execution, i, CosimVariableCausality.OUTPUT)
               for n, i in slaves.items()}
    times, rows = [], []
    while not times or times[-1] < stop_time - 1e-9:
        execution.step(1)
        times.append(execution.status().current_time * 1e-9)
        row = []
        for name, index in slaves.items():
            row += observer.last_real_values(index, [vr for _, vr in outputs[name]])
        rows.append(row)
    columns = [f"{n}.{v}" for n in slaves for v, _ in outputs[n]]
    data = {"time": np.array(times)}
    data.update(zip(columns, np.array(rows).T))
    for name, index in slaves.items():
        params = _real_variables(execution, index, CosimVariableCausality.PARAMETER)
        values = observer.last_real_values(index, [vr for _, vr in params])
        data.update({f"param:{name}.{v}": np.array(x) for (v, _), x in zip(params, values)})
    np.savez(out, **data)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3])
