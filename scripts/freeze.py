"""Print exact pins of every distribution pip installed in this environment.

`pip freeze` also lists egg-info directories shipped inside the ROS wheels (e.g.
``action_msgs==2.3.0``), which are not installable from PyPI; only distributions with an
INSTALLER record are real.
"""

import importlib.metadata as md

print('# Exact pins of every distribution in .venv: ROS 2 Kilted from the PyPI wheels (ros-*),')
print('# colcon, the algorithm libraries, test tools and lint. '
      'setuptools stays < 80 (colcon-core).')
print('# Regenerate after a deliberate upgrade: make freeze')
pins = set()
for dist in md.distributions():
    path = getattr(dist, '_path', None)
    name = dist.metadata['Name']
    if path is not None and (path / 'INSTALLER').exists() and name.lower() != 'pip':
        pins.add(f'{name}=={dist.version}')
for pin in sorted(pins, key=str.lower):
    print(pin)
