"""The operator console agent: a web page for the person beside the robot.

`core.ConsoleCore` keeps the latest state of every run and agent from the bus (pure, testable
without a bus); `edge.ConsoleEdge` feeds it from Zenoh subscriptions; `actions.ConsoleActions`
sends the operator's actions as the CLI does (OperatorRequest on runs/<id>/operator, the estop put);
`web.create_app` is the Starlette app that serves the page, its HTTP API and the live stream
(server-sent events), behind a login token. The browser never speaks Zenoh.
"""
