"""The prosthesis test rig's tools, on top of the generic master.

Commands (registered with the ``cosim`` command line through the
``cosim.plugins`` entry point, :mod:`cosim.rig.plugin`): ``build``,
``crosscheck``, ``calibrate``, ``identify``, ``report``, ``bench``, ``env``.
The rig's Sec. 5 metrics (:mod:`cosim.rig.metrics`) are the analyser the
plugin contributes to every run of a system with a gait reference and a plant.
"""
