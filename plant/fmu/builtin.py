"""The project's own robot FMUs (FMI 2.0 and 3.0 co-simulation), built from plant/fmu/src/robot.c.

``builtin_fmu("kinematic" | "dynamic")`` returns the path of the FMU, building it with gcc on
first use into a cache keyed by the hash of the source (``$FORMATION_FMU_CACHE``, default
``~/.cache/formation-cosim/fmus``). Nothing binary is committed.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Any

from plant.fmu.variables import BUILTIN_MAP, MODELS
from primitives.errors import PlantError
from scenarios.fmu_map import FmuMapSpec

SRC = Path(__file__).resolve().parent / "src" / "robot.c"


def builtin_map(model: str) -> FmuMapSpec:
    """The mapping of the builtin FMU of ``model`` (``kinematic-fmi3``: the kinematic one's)."""
    m = BUILTIN_MAP.get(model.removesuffix("-fmi3"), {})
    return FmuMapSpec(
        inputs=m.get("inputs", {}),
        outputs=m.get("outputs"),
        initial=m.get("initial", {}),
        parameters=m.get("parameters", {}),
        displace=m.get("displace", {}),
        substeps=m.get("substeps", {}).get("substeps"),
    )


def model_description(model: str, guid: str) -> str:
    ident = f"formation_{model}"
    units = sorted({v.unit for v in MODELS[model] if v.unit})
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        (
            f'<fmiModelDescription fmiVersion="2.0" modelName="{ident}" guid="{{{guid}}}" '
            f'description="formation-cosim {model} robot model" generationTool="formation-cosim" '
            'variableNamingConvention="flat" numberOfEventIndicators="0">'
        ),
        f'  <CoSimulation modelIdentifier="{ident}" canHandleVariableCommunicationStepSize="true" '
        + 'canBeInstantiatedOnlyOncePerProcess="false"/>',
        "  <UnitDefinitions>",
        *[f'    <Unit name="{u}"/>' for u in units],
        "  </UnitDefinitions>",
        "  <ModelVariables>",
    ]
    outputs = []
    for i, v in enumerate(MODELS[model], start=1):
        unit = f' unit="{v.unit}"' if v.unit else ""
        if v.causality == "output":
            outputs.append(i)
            lines.append(
                f'    <ScalarVariable name="{v.name}" valueReference="{v.vr}" causality="output" '
                'variability="continuous" initial="calculated" '
                f'description="{v.description}"><Real{unit}/></ScalarVariable>'
            )
        elif v.causality == "input":
            lines.append(
                f'    <ScalarVariable name="{v.name}" valueReference="{v.vr}" causality="input" '
                f'variability="continuous" description="{v.description}"><Real '
                f'start="{v.start}"{unit}/></ScalarVariable>'
            )
        else:
            lines.append(
                f'    <ScalarVariable name="{v.name}" valueReference="{v.vr}" '
                'causality="parameter" variability="fixed" initial="exact" '
                f'description="{v.description}"><Real start="{v.start}"{unit}/></ScalarVariable>'
            )
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    lines += [f'      <Unknown index="{i}" dependencies=""/>' for i in outputs]
    lines += ["    </Outputs>", "    <InitialUnknowns>"]
    lines += [f'      <Unknown index="{i}" dependencies=""/>' for i in outputs]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def cache_dir() -> Path:
    return Path(
        os.environ.get("FORMATION_FMU_CACHE", Path.home() / ".cache" / "formation-cosim" / "fmus")
    )


def builtin_fmu(model: str) -> Path:
    """The project's FMU of ``model``, built on first use (gcc) and cached."""
    if model == "kinematic-fmi3":
        return builtin_fmu3_kinematic()
    if model not in MODELS:
        raise PlantError(f"no builtin FMU for model {model!r} (builtins: {', '.join(MODELS)})")
    header = SRC.parent / "unicycle_rk4.h"
    digest = hashlib.sha256(
        SRC.read_bytes() + header.read_bytes() + model_description(model, "0").encode() + b"1"
    ).hexdigest()[:16]
    out = cache_dir() / digest / f"formation_{model}.fmu"
    if out.exists():
        return out
    ident = f"formation_{model}"
    macro = {"kinematic": "-DMODEL_KINEMATIC", "single_integrator": "-DMODEL_SINGLE"}.get(
        model, "-DMODEL_DYNAMIC"
    )
    guid = str(uuid.uuid5(uuid.NAMESPACE_URL, "formation/" + model + digest))
    with tempfile.TemporaryDirectory() as tmp:
        so = Path(tmp) / f"{ident}.so"
        _compile(
            SRC, so, ["-fvisibility=default", macro, "-DFMI2_FUNCTION_PREFIX="], f"the {model} FMU"
        )
        _pack(
            out,
            {
                "modelDescription.xml": model_description(model, guid).encode(),
                f"binaries/linux64/{ident}.so": so.read_bytes(),
                "sources/robot.c": SRC.read_bytes(),
                "sources/unicycle_rk4.h": header.read_bytes(),
            },
        )
    return out


def _compile(source: Path, so: Path, flags: list[str], what: str) -> None:
    """Build the shared library of an FMU with the machine's C compiler (fmpy's FMI headers
    and ours; no fused multiply-adds, so the numbers are those of the native models)."""
    import fmpy

    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        raise PlantError("building the builtin FMUs needs gcc (apt-get install gcc)")
    headers = Path(fmpy.__file__).resolve().parent / "c-code"
    cmd = [
        gcc,
        "-shared",
        "-fPIC",
        "-O2",
        "-ffp-contract=off",
        *flags,
        f"-I{headers}",
        f"-I{SRC.parent}",
        str(source),
        "-o",
        str(so),
        "-lm",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise PlantError(f"gcc failed building {what}:\n{res.stderr}")


def _pack(out: Path, entries: dict[str, bytes]) -> None:
    """Zip an FMU's files into ``out``, atomically (parallel first uses are safe)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_fmu = out.with_suffix(f".{uuid.uuid4().hex[:6]}.tmp")
    with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries.items():
            z.writestr(name, data)
    os.replace(tmp_fmu, out)


_FMI3_INIT = """fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Model* m = (Model*)instance;
    m->x = m->x0; m->y = m->y0; m->theta = m->theta0; m->v = m->v0; m->w = m->w0;
    m->v_cmd = m->v0; m->w_cmd = m->w0;
    return fmi3OK;
}"""

# the integrator is plant/fmu/src/unicycle_rk4.h, shared with the FMI 2.0 robot
_FMI3_STEP = """    Model* m = (Model*)instance;
    if (!(communicationStepSize > 0.0)) return fmi3Error;
    if (m->dx != 0.0 || m->dy != 0.0 || m->dtheta != 0.0) {
        m->x += m->dx; m->y += m->dy; m->theta += m->dtheta; m->dx = m->dy = m->dtheta = 0.0;
    }
    unicycle_rk4(&m->x, &m->y, &m->theta, m->v_cmd, m->w_cmd, m->d, communicationStepSize,
                 (int)m->substeps);
    m->v = m->v_cmd; m->w = m->w_cmd;
    *eventHandlingNeeded = fmi3False; *terminateSimulation = fmi3False; *earlyReturn = fmi3False;
    *lastSuccessfulTime = currentCommunicationPoint + communicationStepSize;
    return fmi3OK;
}"""


def builtin_fmu3_kinematic() -> Path:
    """The kinematic robot as an FMI 3.0 co-simulation FMU (fmpy's C template, our integrator)."""
    import fmpy
    import jinja2

    header = SRC.parent / "unicycle_rk4.h"
    src_key = (
        _FMI3_INIT
        + _FMI3_STEP
        + repr([(v.name, v.causality, v.start, v.unit) for v in MODELS["kinematic"]])
        + repr(SI_BASE_UNITS)
    ).encode() + header.read_bytes()
    digest = hashlib.sha256(src_key + fmpy.__version__.encode()).hexdigest()[:16]
    out = cache_dir() / digest / "formation_kinematic3.fmu"
    if out.exists():
        return out
    ident = "formation_kinematic3"
    md = _fmi3_model_description(ident, digest)
    templates = Path(fmpy.__file__).resolve().parent / "templates"
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates)), trim_blocks=True)
    xml = _with_units(env.get_template("modelDescription.xml").render(modelDescription=md))
    c = _fmi3_source(
        env.get_template("model.c").render(modelDescription=md, fmpyVersion=fmpy.__version__)
    )
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "model.c").write_text(c)
        so = Path(tmp) / f"{ident}.so"
        _compile(Path(tmp) / "model.c", so, [], "the FMI 3.0 FMU")
        _pack(
            out,
            {
                "modelDescription.xml": xml.encode(),
                f"binaries/x86_64-linux/{ident}.so": so.read_bytes(),
                "sources/model.c": c.encode(),
                "sources/unicycle_rk4.h": header.read_bytes(),
            },
        )
    return out


# the base units of the SI units the builtin FMI 3.0 robot declares
SI_BASE_UNITS = {"m": 'm="1"', "rad": 'rad="1"', "m/s": 'm="1" s="-1"', "rad/s": 'rad="1" s="-1"'}


def _with_units(xml: str) -> str:
    """fmpy's FMI 3.0 model description (its template writes no units) with the variables'
    units and their definitions (fmpy's ModelDescription is not written by a template of ours)."""
    units = {v.name: v.unit for v in MODELS["kinematic"] if v.unit}
    for name, unit in units.items():
        tag = f'<Float64 name="{name}" '
        if tag not in xml:
            raise PlantError("fmpy's FMI 3.0 template changed: cannot declare the robot's units")
        xml = xml.replace(tag, f'{tag}unit="{unit}" ', 1)
    defs = "".join(
        f'\n    <Unit name="{u}"><BaseUnit {SI_BASE_UNITS[u]}/></Unit>'
        for u in sorted(set(units.values()))
    )
    end = xml.index(">", xml.index("<CoSimulation")) + 1
    return xml[:end] + f"\n\n  <UnitDefinitions>{defs}\n  </UnitDefinitions>" + xml[end:]


def _fmi3_model_description(ident: str, digest: str) -> Any:
    """fmpy's ModelDescription of the FMI 3.0 kinematic robot (the variables of ``MODELS``)."""
    from fmpy.model_description import (
        CoSimulation,
        DefaultExperiment,
        ModelDescription,
        ModelVariable,
        Unknown,
    )

    md = ModelDescription()
    md.fmiVersion = "3.0"
    md.modelName = ident
    md.description = "formation-cosim kinematic robot model (FMI 3.0)"
    md.generationTool = "formation-cosim"
    md.generationDateAndTime = "2026-01-01T00:00:00Z"
    md.instantiationToken = str(uuid.uuid5(uuid.NAMESPACE_URL, "formation/kinematic3/" + digest))
    md.coSimulation = CoSimulation(modelIdentifier=ident)
    md.defaultExperiment = DefaultExperiment(startTime="0.0", stopTime="1.0", stepSize="0.01")
    md.modelVariables = [
        ModelVariable(
            name="time",
            valueReference=0,
            type="Float64",
            causality="independent",
            variability="continuous",
            description="time",
        )
    ]
    for i, v in enumerate(MODELS["kinematic"], start=1):
        mv = ModelVariable(
            name=v.name,
            valueReference=i,
            type="Float64",
            causality=v.causality,
            variability="fixed" if v.causality == "parameter" else "continuous",
            description=v.description,
            start=None if v.causality == "output" else str(v.start),
        )
        md.modelVariables.append(mv)
        if v.causality == "output":
            md.outputs.append(Unknown(variable=mv))
            md.initialUnknowns.append(Unknown(variable=mv))
    return md


def _fmi3_source(template: str) -> str:
    """fmpy's FMI 3.0 C template with our initialisation and our integrator's step."""
    c = template.replace("#include <string.h>", '#include <string.h>\n#include "unicycle_rk4.h"', 1)
    init_old = (
        "fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {\n"
        "    UNUSED(instance);\n    return fmi3OK;\n}"
    )
    if init_old not in c:
        raise PlantError("fmpy's FMI 3.0 template changed: cannot build the FMI 3.0 robot FMU")
    c = c.replace(init_old, _FMI3_INIT)
    start = c.index("fmi3Status fmi3DoStep(")
    body = c.index("{", start) + 1
    end = c.index("return fmi3OK;\n}", body) + len("return fmi3OK;\n}")
    return c[:body] + "\n" + _FMI3_STEP + c[end:]
