"""udit-client: act through a policy that ``udit serve`` serves, from a process with numpy and pyzmq
only (a robot's control loop)::

    from udit_client import PolicyClient

    with PolicyClient("tcp://gpu-box:5555", token=secret) as policy:
        policy.reset(seed=0)
        action = policy.act(obs)  # obs: {key: array} of one step, as the served policy's info names

It is the same client as ``udit.serve.client`` in udit itself (the same files, shipped twice).
"""

from udit_client.errors import UditError
from udit_client.serve.client import PolicyClient

__all__ = ["PolicyClient", "UditError"]
