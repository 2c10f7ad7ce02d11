"""Load a URDF into MuJoCo (works on mujoco 3.3.0 and newer).

MuJoCo's URDF importer needs absolute mesh paths (``package://`` is not understood, and 3.3.0
strips mesh folders unless ``strippath="false"``) and, to keep links on fixed joints such as
``panda_hand_tcp`` as bodies, ``fusestatic="false"``. For kinematics-only use the geometry and
inertia can be dropped (``kinematics_only=True``), which also avoids mesh formats MuJoCo
cannot read (.dae) and the inertia checks some URDFs fail (tiago_dual).
"""

from __future__ import annotations

from pathlib import Path

from lxml import etree

from ..assets import resolve_package_uris
from ..exceptions import RobotDescriptionError

_DROP_ALWAYS = ("transmission", "gazebo")


def urdf_to_mujoco_xml(urdf: str | Path, kinematics_only: bool = True) -> str:
    """URDF file/XML -> URDF XML that ``mujoco.MjModel.from_xml_string`` compiles."""
    text = str(urdf)
    urdf_dir = None
    if not text.lstrip().startswith("<"):
        path = Path(text)
        urdf_dir = path.parent
        text = path.read_text()
    text = resolve_package_uris(text, urdf_dir)
    try:
        root = etree.fromstring(text.encode())
    except etree.XMLSyntaxError as err:
        raise RobotDescriptionError(f"malformed URDF XML: {err}") from err
    drop = _DROP_ALWAYS + (("visual", "collision", "inertial") if kinematics_only else ("visual",))
    for tag in drop:
        for elem in root.iter(tag):
            elem.getparent().remove(elem)
    for link in root.iter("link"):  # unnamed collisions make MuJoCo warn once per geom
        for i, elem in enumerate(link.findall("collision")):
            if not elem.get("name"):
                elem.set("name", f"{link.get('name')}_collision{i}")
    for elem in root.findall("mujoco"):
        root.remove(elem)
    mj = etree.SubElement(root, "mujoco")
    compiler = etree.SubElement(mj, "compiler", strippath="false", discardvisual="true", fusestatic="false")
    if kinematics_only:
        compiler.attrib.update({"boundmass": "0.001", "boundinertia": "0.000001"})
    return etree.tostring(root, encoding="unicode")


def load_urdf_in_mujoco(urdf: str | Path, kinematics_only: bool = True) -> object:
    """Compile a URDF with MuJoCo; returns ``mujoco.MjModel``."""
    import mujoco

    xml = urdf_to_mujoco_xml(urdf, kinematics_only)
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as err:
        raise RobotDescriptionError(f"MuJoCo could not compile the URDF: {err}") from err
