"""`tsic-rig`'s lifecycle bring-up against a stand-in controller (real rclpy, one process)
that loses a change_state request or its answer, as rmw can when a server answers
before it has matched the client (one layer: the rig's side of the services)."""

import os

import pytest
import rclpy
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.task import Future

from tsic_ros.nodes.inprocess import SpinThread
from tsic_ros.tools import rig as rig_tool

DOMAIN = 230 + os.getpid() % 2  # apart from the other tests' 1..229
TARGET = {Transition.TRANSITION_CONFIGURE: State.PRIMARY_STATE_INACTIVE,
          Transition.TRANSITION_ACTIVATE: State.PRIMARY_STATE_ACTIVE}


class StandInController:
    """/controller/change_state and /controller/get_state. The first `lose` transition
    requests are neither carried out nor answered; the first `unanswered` ones are carried
    out but not answered; with `refuse`, every one is refused."""

    def __init__(self, lose=0, unanswered=0, refuse=False):
        self.state = State.PRIMARY_STATE_UNCONFIGURED
        self.requests = 0
        self._lose, self._unanswered, self._refuse = lose, unanswered, refuse
        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=DOMAIN)
        self.node = rclpy.create_node('controller', context=self._context,
                                      start_parameter_services=False)
        group = ReentrantCallbackGroup()
        self.node.create_service(ChangeState, '/controller/change_state', self._change,
                                 callback_group=group)
        self.node.create_service(GetState, '/controller/get_state', self._get,
                                 callback_group=group)
        executor = MultiThreadedExecutor(num_threads=4, context=self._context)
        executor.add_node(self.node)
        self._spin = SpinThread(executor)

    async def _change(self, request, response):
        self.requests += 1
        n = self.requests
        response.success = not self._refuse
        if n > self._lose and response.success:
            self.state = TARGET[request.transition.id]
        if n <= self._lose or n <= self._unanswered:
            await Future()  # never done: no answer, as if rmw had dropped it
        return response

    def _get(self, _request, response):
        response.current_state.id = self.state
        return response

    def close(self):
        self._spin.close()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._context)


@pytest.fixture
def rig(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAIN))
    monkeypatch.setattr(rig_tool, 'RESEND_S', 0.3)
    rig = rig_tool.Rig(rig_tool.parse_args(['--out', str(tmp_path)]), dict(os.environ))
    rig.open_probe()
    yield rig
    rig.close_probe()


def _through(rig, controller, transition):
    try:
        return rig.change_state(transition, TARGET[transition])
    finally:
        controller.close()


def test_an_answered_transition_is_taken_once(rig):
    controller = StandInController()
    assert _through(rig, controller, Transition.TRANSITION_CONFIGURE) is True
    assert controller.requests == 1


def test_a_transition_whose_answer_is_lost_is_known_by_the_state_and_not_sent_again(rig):
    controller = StandInController(unanswered=1)
    assert _through(rig, controller, Transition.TRANSITION_CONFIGURE) is True
    assert controller.requests == 1  # a second configure would have been refused


def test_a_lost_transition_request_is_sent_again(rig):
    controller = StandInController(lose=1)
    assert _through(rig, controller, Transition.TRANSITION_CONFIGURE) is True
    assert controller.requests == 2
    assert controller.state == State.PRIMARY_STATE_INACTIVE


def test_a_refused_transition_is_a_refusal(rig):
    controller = StandInController(refuse=True)
    assert _through(rig, controller, Transition.TRANSITION_CONFIGURE) is False
    assert controller.requests == 1
