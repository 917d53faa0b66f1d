"""softarm: the one-section soft robotic arm of Azizkhani, Godage and Chen,
"Dynamic Control of Soft Robotic Arm", as plain Python (no FMI in the model modules).

Modules, one per physical idea:
    parameters  the paper's parameters and initial condition
    smooth      the smooth arc kernels sin(a)/a, (1-cos a)/a^2, ... in z = a^2
    kinematics  constant-curvature forward/inverse kinematics and their derivatives
    dynamics    M, C, G (Lagrangian, Gauss-Legendre shape integrals), forward dynamics
    hysteresis  Bouc-Wen actuator hysteresis
    integrator  the ROS2 Rosenbrock-W method
    plant       the plant x' = f(x, tau) and its stepping

Only relative imports are used inside the package: each FMU bundles its own renamed copy.
"""
