"""The paper's numbers (robot, motors, drives, controller), in one module both processes
import: :mod:`dualarm_hil.paper.parameters`."""
