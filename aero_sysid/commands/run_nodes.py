"""``aero-sysid run --params-file FILE``: sampler, trainer and estimator in one process.

The three nodes share one multi-threaded executor: each node's callbacks stay mutually
exclusive (its default callback group), but the trainer's training step runs beside the
estimator's callbacks instead of stalling them. Ctrl-C stops all three cleanly.
"""

import argparse
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from aero_sysid.errors import ConfigError
from aero_sysid.nodes.estimator_node import EstimatorNode
from aero_sysid.nodes.sampler_node import SamplerNode
from aero_sysid.nodes.trainer_node import TrainerNode


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``aero-sysid run``."""
    parser.add_argument('--params-file', type=Path, required=True,
                        help='ROS 2 parameter file (vehicle block and node sections)')
    parser.add_argument('--use-sim-time', action='store_true', help='follow /clock')


def run(args: argparse.Namespace) -> int:
    """Spin the three nodes until Ctrl-C; returns 0."""
    if not args.params_file.is_file():
        raise ConfigError(f'{args.params_file}: parameter file not found')
    ros_args = ['--ros-args', '--params-file', str(args.params_file)]
    if args.use_sim_time:
        ros_args += ['-p', 'use_sim_time:=true']
    rclpy.init(args=ros_args)
    nodes: list[Node] = []
    executor = MultiThreadedExecutor(num_threads=3)
    try:
        for node_class in (SamplerNode, TrainerNode, EstimatorNode):
            nodes.append(node_class())
            executor.add_node(nodes[-1])
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
