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
