"""The simulator nodes' executables (console scripts): see sprayer_control.ros.entry."""

from sprayer_control.ros.entry import run_quietly


def flow_plant():
    """``flow_plant``: the simulated valve, boom piping and flowmeter as a ROS 2 node."""
    return run_quietly('sprayer_sim.nodes.flow_plant')


def boom_plant():
    """``boom_plant``: the simulated cylinder, flexible boom and field crossing as a ROS 2 node."""
    return run_quietly('sprayer_sim.nodes.boom_plant')


def ultrasonic_sensor():
    """``ultrasonic_sensor``: the boom's ultrasonic height sensor as a ROS 2 node."""
    return run_quietly('sprayer_sim.nodes.ultrasonic_sensor')


def sim_clock():
    """``sim_clock``: the simulation's time source and scenario player."""
    return run_quietly('sprayer_sim.nodes.sim_clock')
