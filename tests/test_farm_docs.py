"""docs/farm.md's job templates: the OpenJD template validates (openjd-model) and its command lines parse."""

from __future__ import annotations

import pathlib
import re

import pytest

from vdbflow.cli import build_parser, join_dash_values
from vdbflow.core.framespec import parse_frames

ROOT = pathlib.Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "docs" / "farm" / "vdbflow-shot.openjd.yaml"

openjd = pytest.importorskip("openjd.model")


def _job(frames="-11-30", chunk="12"):
    from openjd.model import (
        DocumentType,
        create_job,
        decode_job_template,
        document_string_to_object,
        preprocess_job_parameters,
    )

    doc = document_string_to_object(document=TEMPLATE.read_text(), document_type=DocumentType.YAML)
    jt = decode_job_template(template=doc, supported_extensions=["TASK_CHUNKING"])
    vals = preprocess_job_parameters(
        job_template=jt,
        job_parameter_values={
            "Scene": "/shots/a.usd",
            "KeyFrame": "/shots/k.svg",
            "OutDir": "/shots/out",
            "Frames": frames,
            "ChunkSize": chunk,
        },
        job_template_dir=TEMPLATE.parent,
        current_working_dir=ROOT,
    )
    return jt, create_job(job_template=jt, job_parameter_values=vals), vals


def _argv(step, params: dict, task: dict) -> list[str]:
    def sub(text):
        text = re.sub(r"\{\{Param\.(\w+)\}\}", lambda m: str(params[m.group(1)].value), text)
        return re.sub(r"\{\{Task\.Param\.(\w+)\}\}", lambda m: str(task[m.group(1)].value), text)

    on_run = step.script.actions.onRun
    assert on_run.command == "vdbflow"
    return [sub(a) for a in on_run.args]


def test_openjd_template_validates_and_chunks_cover_the_frames():
    from openjd.model import StepParameterSpaceIterator

    jt, job, vals = _job()
    assert [s.name for s in jt.steps] == ["export", "advect", "render"]
    parser = build_parser()
    for step in job.steps:
        tasks = list(StepParameterSpaceIterator(space=step.parameterSpace)) if step.parameterSpace else [{}]
        frames = []
        for task in tasks:
            argv = _argv(step, vals, task)
            args = parser.parse_args(join_dash_values(argv))  # vdbflow accepts the task's command line
            assert args.command == step.name and args.progress == "openjd"
            if "Chunk" in task:
                spec = parse_frames(task["Chunk"].value)
                assert args.frames.frames == spec.frames
                frames += list(spec.frames)
        if step.name in ("export", "render"):
            assert len(tasks) > 1 and sorted(frames) == list(range(-11, 31))


def test_docs_farm_page_names_every_farm():
    text = (ROOT / "docs" / "farm.md").read_text()
    for word in (
        "Deadline",
        "OpenCue",
        "#FRAME_START#",
        "#FRAME_END#",
        "openjd",
        "Tractor",
        "farm/vdbflow-shot.openjd.yaml",
        "130",
    ):
        assert word in text, word
