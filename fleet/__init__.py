"""What the fleet computes: kinematics, planning, formation geometry, LTV-MPC, simulation.

Pure: nothing in this package imports zenoh or serial, opens a socket or sleeps.
"""
