"""Physics and control laws of the prosthesis test robot, in plain Python + numpy.

Nothing in this package knows about FMI: the adapters in ``fmus/`` map FMI
variables onto these functions and classes, and the analysis tools in
``cosim/`` may call them for model-based checks.

Conventions (Richter & Simon, JDSMC 2014, Fig. 2 and 3; see ``kinematics``):

* world frame: x0 horizontal and forward, z0 vertical and positive DOWN;
* q1: hip vertical slide position along +z0 (positive moves the hip down), m;
* q2: thigh angle from the horizontal x0 axis, positive rotating the thigh
  down (hanging straight down is q2 = pi/2), rad; the biomechanics thigh
  angle is its complement q2v = pi/2 - q2 (flexion positive);
* q3: knee angle relative to the thigh, 0 straight, positive in flexion, rad.

All interfaces are in SI units.
"""

__version__ = "0.1.0"
