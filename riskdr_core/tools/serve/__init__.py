"""``riskdr serve``: the planner of one run config as a gRPC service (docs/robot.md).

* ``planner.proto``: the service ``riskdr.serve.v1.Planner``, shipped as package data, and
  ``planner_pb2.py`` / ``planner_pb2_grpc.py`` generated from it by grpcio-tools 1.85.1
  (regenerate from the repository root with ``python -m grpc_tools.protoc -I.
  --python_out=. --grpc_python_out=. riskdr_core/tools/serve/planner.proto``);
* :mod:`~riskdr_core.tools.serve.core`: the plan board (state, writer lease, plan age and
  deadline, request limits, fault log), without a transport;
* :mod:`~riskdr_core.tools.serve.replan`: the run's planner from any state, and the replan
  loop's thread;
* :mod:`~riskdr_core.tools.serve.server`: the gRPC handlers and ``PlanServer``;
* :mod:`~riskdr_core.tools.serve.client`: the Python client (``riskdr_core.PlanClient``).

Importing this package imports nothing (grpc comes with the server and client modules);
the server and the client need ``pip install "riskdr[serve]"``.
"""
