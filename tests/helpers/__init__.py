"""The tests' helpers, importable as ``helpers`` (pytest.ini puts tests/ on the path; the benchmarks
reach the same files through the bench/helpers link):

- ``graph``        real ``ros2 run`` processes; waiting for a condition instead of sleeping (``wait_for``,
  ``spin_until``, ``wait_recorded``); services and parameters
- ``agent_graph``  a scripted environment for graph tests of the agent node
- ``testpub``      a publisher script of known messages (run as a process) and the steps it sends
- ``foxglove_client`` a Foxglove WebSocket protocol client
- ``browser``      headless Chromium through Playwright
- ``netns``, ``sysdeps``  a loopback-only network namespace; the Debian packages the tests need
  (``python tests/helpers/sysdeps.py`` installs them, scripts/test runs it)
- ``footage``      real footage for the tracker (fetched into .cache/)
- ``ports``        a free loopback port
- ``first_day``    the first day at the rig in a browser (issue 22): the journey both configurations'
  tests run
"""
