"""Build DielectricTube.fmu: pythonfmu packs the slave and the solver package; this module then completes the
modelDescription (units, descriptions, output dependencies, initial unknowns) and puts a small loader of the
project's own in front of pythonfmu's binary (``wrapper.c``, compiled here with gcc) so that C importers load it.

Layout of the FMU::

    modelDescription.xml
    binaries/linux64/DielectricTube.so       the loader (wrapper.c)
    binaries/linux64/pythonfmu-export.so     pythonfmu's export library
    resources/DielectricTube.py              the slave (from slave_template.py)
    resources/_detube_<version>/             this package, renamed so it cannot collide with a host's detube
    resources/pythonfmu/                     pythonfmu itself
"""
import os
import shutil
import subprocess
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET
from xml.dom.minidom import parseString

from .. import __version__
from ..errors import DetubeError
from .interface import INPUTS, MODEL_NAME, OUTPUTS, PARAMETERS, VARIABLES

HERE = Path(__file__).resolve().parent
PACKAGE_DIR = HERE.parent
SHIPPED_PACKAGE = "_detube_" + __version__.replace(".", "_")

#: SI base-unit exponents of every unit the interface uses
UNITS = {
    "m": dict(m=1), "N": dict(kg=1, m=1, s=-2), "V": dict(kg=1, m=2, s=-3, A=-1), "C": dict(s=1, A=1),
    "F": dict(kg=-1, m=-2, s=4, A=2), "Pa": dict(kg=1, m=-1, s=-2), "V/m": dict(kg=1, m=1, s=-3, A=-1),
    "m/N": dict(kg=-1, s=2), "kg/m3": dict(kg=1, m=-3), "kg": dict(kg=1), "J": dict(kg=1, m=2, s=-2),
}


class BuildError(DetubeError):
    pass


def libpython_path():
    """The shared libpython of the running interpreter (compiled into the loader as its default)."""
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY") or ""
    path = os.path.join(libdir, name)
    return path if os.path.exists(path) else name


def _compile_loader(dest):
    cc = shutil.which(os.environ.get("CC", "gcc"))
    if cc is None:
        raise BuildError("no C compiler (gcc) found: it is needed to build the FMU's loader")
    soname = sysconfig.get_config_var("INSTSONAME") or "libpython3.so"
    cmd = [cc, "-O2", "-shared", "-fPIC", "-Wl,-z,nodelete", "-o", str(dest), str(HERE / "wrapper.c"), "-ldl",
           f'-DDETUBE_LIBPYTHON="{libpython_path()}"', f'-DDETUBE_LIBPYTHON_SONAME="{soname}"']
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise BuildError(f"compiling the FMU loader failed: {' '.join(cmd)}\n{p.stderr}")


def _model_description(xml_bytes):
    root = ET.fromstring(xml_bytes)
    spec = {v.name: v for v in VARIABLES}
    # unit definitions go right after CoSimulation (schema order)
    used = sorted({v.unit for v in VARIABLES if v.unit})
    units = ET.Element("UnitDefinitions")
    for u in used:
        e = ET.SubElement(units, "Unit", name=u)
        ET.SubElement(e, "BaseUnit", {k: str(x) for k, x in UNITS[u].items()})
    cs = root.find("CoSimulation")
    root.insert(list(root).index(cs) + 1, units)
    index = {}
    for i, sv in enumerate(root.find("ModelVariables"), start=1):
        v = spec[sv.get("name")]
        index[v.name] = i
        sv.set("description", v.description)
        typed = sv[0]  # the Real/Integer/Boolean/String element
        if v.type == "Real" and v.unit:
            typed.set("unit", v.unit)
        if v.type == "Real" and v.name in ("force", "B", "L", "H", "b", "mu", "breakdown_field", "density"):
            typed.set("min", "0")
    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    inputs = " ".join(str(index[v.name]) for v in INPUTS)
    known = " ".join(str(index[v.name]) for v in INPUTS + PARAMETERS)
    outs = ET.SubElement(structure, "Outputs")
    for v in OUTPUTS:
        ET.SubElement(outs, "Unknown", index=str(index[v.name]), dependencies=inputs)
    init = ET.SubElement(structure, "InitialUnknowns")
    for v in OUTPUTS:
        ET.SubElement(init, "Unknown", index=str(index[v.name]), dependencies=known)
    root.set("description", root.get("description", ""))
    return parseString(ET.tostring(root, "utf-8")).toprettyxml(encoding="UTF-8")


def build_fmu(outdir=".", log=print):
    """Write ``outdir/DielectricTube.fmu`` and return its path."""
    from pythonfmu.builder import FmuBuilder

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    target = outdir / f"{MODEL_NAME}.fmu"
    with tempfile.TemporaryDirectory(prefix="detube_fmu_") as tmp:
        tmp = Path(tmp)
        src = tmp / "src"
        src.mkdir()
        shutil.copytree(PACKAGE_DIR, src / SHIPPED_PACKAGE,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.c", "slave_template.py"))
        script = src / f"{MODEL_NAME}.py"
        text = (HERE / "slave_template.py").read_text()
        script.write_text(text.replace("PACKAGE", SHIPPED_PACKAGE).replace("VERSION", __version__))
        raw = FmuBuilder.build_FMU(script, dest=tmp / "raw", project_files=[src / SHIPPED_PACKAGE],
                                   canGetAndSetFMUstate=True, canSerializeFMUstate=True,
                                   canHandleVariableCommunicationStepSize=True)
        loader = tmp / "loader.so"
        _compile_loader(loader)
        part = target.with_suffix(".fmu.part")
        with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zout:
            for item in zin.infolist():
                name = item.filename
                if name.startswith("binaries/") and not name.startswith("binaries/linux64/"):
                    continue  # only linux64 has the loader; other platforms are not offered
                data = zin.read(name)
                if name == "modelDescription.xml":
                    data = _model_description(data)
                elif name == f"binaries/linux64/{MODEL_NAME}.so":
                    name = "binaries/linux64/pythonfmu-export.so"
                zout.writestr(name, data)
            zout.write(loader, f"binaries/linux64/{MODEL_NAME}.so")
        os.replace(part, target)
    log(f"wrote {target}")
    return target


def source_hash():
    """A digest of everything that goes into the FMU (this package, pythonfmu's version, the libpython)."""
    import hashlib

    import pythonfmu

    h = hashlib.sha256()
    for p in sorted(PACKAGE_DIR.rglob("*")):
        if p.suffix in (".py", ".c") and "__pycache__" not in p.parts:
            h.update(str(p.relative_to(PACKAGE_DIR)).encode())
            h.update(p.read_bytes())
    h.update(pythonfmu.__version__.encode())
    h.update(libpython_path().encode())
    return h.hexdigest()[:16]


def cached_fmu(cache_dir=None, log=print):
    """The FMU built from the present sources, built once into a cache folder (``$DETUBE_CACHE`` or
    ``~/.cache/detube``) and reused while the sources do not change."""
    root = Path(cache_dir or os.environ.get("DETUBE_CACHE") or Path.home() / ".cache" / "detube")
    folder = root / f"fmu-{source_hash()}"
    path = folder / f"{MODEL_NAME}.fmu"
    if not path.exists():
        build_fmu(folder, log=log)
    return path
