"""`scripts/set-param NODE NAME VALUE`: change a node's parameter without ros2cli (what `ros2 param set` does).

The value is read as YAML and coerced to the parameter's current type (so
`2e-6` and `5` can set a double), then the node's parameter callback
decides; a refusal comes back with its reason.
"""

from __future__ import annotations

import argparse
import sys

import rclpy
import yaml
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter


def _call(node: Node, service_type, target: str, service: str, request, timeout_s: float):
    client = node.create_client(service_type, f"/{target.lstrip('/')}/{service}")
    if not client.wait_for_service(timeout_sec=timeout_s):
        raise TimeoutError(f"node {target} not found (no {service} service after {timeout_s} s; same ROS_DOMAIN_ID?)")
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout_s)
    if future.result() is None:
        raise TimeoutError(f"{target} did not answer {service}")
    return future.result()


def coerce(text: str, current_type: int):
    """The command-line text as a value of the parameter's current type where that is unambiguous."""
    value = yaml.safe_load(text)
    if current_type == ParameterType.PARAMETER_DOUBLE and not isinstance(value, bool):
        try:
            return float(value)
        except (TypeError, ValueError):
            return value
    if current_type == ParameterType.PARAMETER_STRING:
        return text
    return value


def set_parameter(node: Node, target: str, name: str, text: str, timeout_s: float = 10.0) -> tuple[bool, str, object]:
    """Set parameter `name` of node `target` from text; returns (successful, reason, value sent)."""
    current = _call(node, GetParameters, target, "get_parameters", GetParameters.Request(names=[name]), timeout_s).values
    if not current or current[0].type == ParameterType.PARAMETER_NOT_SET:
        return False, f"{target} has no parameter {name!r}", None
    value = coerce(text, current[0].type)
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    result = _call(node, SetParameters, target, "set_parameters", request, timeout_s).results[0]
    return result.successful, result.reason, value


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("node", help="e.g. hexapole_controller")
    parser.add_argument("name", help="e.g. minimum_variance_gain_n_per_m")
    parser.add_argument("value", help="e.g. 1.5e-6, true, proportional")
    args = parser.parse_args(argv)
    rclpy.init()
    node = Node("hexapole_set_param")
    try:
        ok, reason, value = set_parameter(node, args.node, args.name, args.value)
    except TimeoutError as error:
        print(f"set-param: {error}", file=sys.stderr)
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"set {args.node} {args.name} = {value!r}" if ok else f"refused: {args.node} {args.name} = {args.value}: {reason}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
