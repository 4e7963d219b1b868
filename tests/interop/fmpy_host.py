"""The C host's call sequence through fmpy's FMU2Slave, for comparison.

Usage: python fmpy_host.py PLAN_FILE

Reads the plan format of ``c_host.c`` and prints the same CSV (``%.17g``),
then ``DONE`` after terminating and freeing every instance.
"""

import sys

from fmpy.fmi2 import FMU2Slave


def read_plan(path):
    plan = {"fmus": [], "inputs": [], "outputs": []}
    with open(path) as file:
        for line in file:
            key, *fields = line.split()
            if key == "STEPS":
                plan["steps"] = int(fields[0])
            elif key == "H":
                plan["h"] = float(fields[0])
            elif key == "FMU":
                plan["fmus"].append(fields)
            elif key == "IN":
                plan["inputs"].append((int(fields[0]), int(fields[1]),
                                       [float(v) for v in fields[2:]]))
            elif key == "OUT":
                plan["outputs"].append((int(fields[0]), fields[1], int(fields[2])))
    return plan


def row(t, slaves, outputs):
    values = []
    for index, kind, vr in outputs:
        if kind == "B":
            values.append("1" if slaves[index].getBoolean([vr])[0] else "0")
        else:
            values.append("%.17g" % slaves[index].getReal([vr])[0])
    return ",".join(["%.17g" % t] + values)


def main(path):
    plan = read_plan(path)
    slaves = []
    for directory, identifier, guid, name in plan["fmus"]:
        slave = FMU2Slave(guid=guid, unzipDirectory=directory, modelIdentifier=identifier,
                          instanceName=name)
        slave.instantiate(loggingOn=True)
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slaves.append(slave)
    print(",".join(["time"] + [str(i) for i in range(len(plan["outputs"]))]))
    print(row(0.0, slaves, plan["outputs"]))
    h = plan["h"]
    for k in range(plan["steps"]):
        for index, vr, values in plan["inputs"]:
            slaves[index].setReal([vr], [values[k]])
        for slave in slaves:
            slave.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        print(row((k + 1) * h, slaves, plan["outputs"]))
    for slave in slaves:
        slave.terminate()
        slave.freeInstance()
    print("DONE", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
