"""``python -m fish_node MODULE[:ATTRIBUTE] ...``: print the README parameter rows of node modules."""

import sys

from .parameters import readme_rows

for name in sys.argv[1:] or ['q_agent.agent_node']:
    print('\n'.join(readme_rows(*name.split(':'))))
