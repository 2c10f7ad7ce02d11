"""Small hand-written URDFs for tests (exact analytic FK)."""

TWO_LINK = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="l2"/><child link="tip"/><origin xyz="0.25 0 0" rpy="0 0 0"/>
  </joint>
  {extra}
</robot>
"""

MIMIC_EXTRA = """
  <link name="finger"/>
  <joint name="finger_joint" type="prismatic">
    <parent link="l2"/><child link="finger"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.1" effort="1" velocity="1"/>
    <mimic joint="j1" multiplier="0.5" offset="0.02"/>
  </joint>
"""


def two_link(extra: str = "") -> str:
    return TWO_LINK.replace("{extra}", extra)


def with_joint_type(kind: str) -> str:
    """The two-link arm whose second joint has type ``kind``."""
    return two_link().replace('name="j2" type="revolute"', f'name="j2" type="{kind}"')


NO_JOINTS = """<?xml version="1.0"?><robot name="lonely"><link name="base"/></robot>"""

# A sensor on the base, reached through fixed joints only: its pose is a constant.
SENSOR_EXTRA = """
  <link name="mount"/>
  <link name="sensor"/>
  <joint name="mount_joint" type="fixed">
    <parent link="base"/><child link="mount"/><origin xyz="0 0.2 0.3" rpy="0 0 1.0"/>
  </joint>
  <joint name="sensor_joint" type="fixed">
    <parent link="mount"/><child link="sensor"/><origin xyz="0.1 0 0" rpy="0.5 0 0"/>
  </joint>
"""

# Two fingers on l2: finger_b mimics finger_a (whose joint is NOT on finger_b's path), finger_c
# mimics finger_b (a mimic chain), and finger_d names a master the file does not have.
FINGERS_EXTRA = """
  <link name="finger_a"/>
  <link name="finger_b"/>
  <link name="finger_c"/>
  <link name="finger_d"/>
  <joint name="finger_a_joint" type="prismatic">
    <parent link="l2"/><child link="finger_a"/><origin xyz="0.1 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="1" velocity="1"/>
  </joint>
  <joint name="finger_b_joint" type="prismatic">
    <parent link="l2"/><child link="finger_b"/><origin xyz="0.1 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.04" upper="0" effort="1" velocity="1"/>
    <mimic joint="finger_a_joint" multiplier="-1" offset="0.01"/>
  </joint>
  <joint name="finger_c_joint" type="prismatic">
    <parent link="finger_b"/><child link="finger_c"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="0.1" effort="1" velocity="1"/>
    <mimic joint="finger_b_joint" multiplier="2" offset="0.003"/>
  </joint>
  <joint name="finger_d_joint" type="revolute">
    <parent link="l2"/><child link="finger_d"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
    <mimic joint="no_such_joint"/>
  </joint>
"""

# A wheel (continuous joint, no limits) after the two-link arm.
WHEEL_EXTRA = """
  <link name="wheel"/>
  <joint name="wheel_joint" type="continuous">
    <parent link="l2"/><child link="wheel"/><origin xyz="0.25 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
"""


def with_j2_limit(limit: str) -> str:
    """The two-link arm with ``<limit .../>`` of joint j2 replaced by ``limit``."""
    text = two_link()
    head, tail = text.split('<joint name="j2"', 1)
    old = '<limit lower="-3" upper="3" effort="1" velocity="1"/>'
    return head + '<joint name="j2"' + tail.replace(old, limit, 1)
