"""A node's last words: logged while its context lives, else printed as its logger would.

After a signal rclpy shuts the context down before the node is destroyed, and with it the
node's /rosout publisher: a log call then prints the line and an rcl error about the
publisher. What a node says while it closes goes through :func:`log`.
"""

import sys

import rclpy

__all__ = ['log']


def log(node, level, text):
    """`text` at `level` ('info', 'warning', 'error') from `node`, to its logger while
    its context is up, else to stderr in the logger's format."""
    if rclpy.ok(context=node.context):
        getattr(node.get_logger(), level)(text)
    else:
        print(f'[{level.upper()}] [{node.get_name()}]: {text}', file=sys.stderr)
