"""Hatchling build hook: compile the C extension modules (``EXTENSIONS``: stage 1's loop,
``fdi_audit.stage1._stage1``, the bulk MCAP path's, ``fdi_audit.logs._mcap``, and stage 2's
small linear algebra, ``fdi_audit.stage2._ddc``) when the
wheel is built, so nothing compiles when fdi-audit runs. setuptools' build_ext finds this
Python's compiler, flags and headers.

A wheel gets the modules from a temporary folder and a platform tag. The source tree gets them
too, next to the sources (renamed into place: a running process keeps the file it has): an
editable install imports them there, and so do `python -m pytest` and `python -m fdi_audit`
run in a checkout after `pip install .` (the current folder comes first on sys.path)."""

import hashlib
import os
import shutil
import sysconfig
import tempfile

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

#: module name: (source, headers it includes)
EXTENSIONS = {
    "fdi_audit.stage1._stage1": ("fdi_audit/stage1/_stage1.c", ["fdi_audit/stage1/stage1_loop.h"]),
    "fdi_audit.logs._mcap": ("fdi_audit/logs/_mcap.c", []),
    "fdi_audit.stage2._ddc": ("fdi_audit/stage2/_ddc.c", []),
}
# -ffp-contract=off: no fused multiply-add, so every product and sum is rounded as in numpy's
# reference tracker (the estimator and the window sums bit for bit; the window fits, updated
# rather than recomputed, to rounding: stage1_loop.h); -O2 after Python's own -O3 wins
FLAGS = ["-O2", "-ffp-contract=off"]


def source_digest(root: str, files: list[str]) -> str:
    """sha256 of the files' bytes in this order: the extension holds it as SOURCE_SHA256, and
    fdi_audit/stage1/tracker.py refuses a module whose sources beside it differ (edited since)."""
    digest = hashlib.sha256()
    for name in files:
        with open(os.path.join(root, name), "rb") as f:
            digest.update(f.read())
    return digest.hexdigest()


def replace_file(built: str, target: str) -> None:
    """Copy ``built`` to ``target`` through a rename: a running process keeps the file it has."""
    shutil.copyfile(built, target + ".new")
    os.chmod(target + ".new", 0o755)
    os.replace(target + ".new", target)


def build_extensions(root: str, out: str) -> dict[str, str]:
    """Compile the modules into ``out``; returns {module name: path of the built file}."""
    from setuptools import Distribution, Extension

    exts = [Extension(name, [src], depends=deps, extra_compile_args=FLAGS,
                      define_macros=[("SOURCE_SHA256", f'"{source_digest(root, [src, *deps])}"')])
            for name, (src, deps) in EXTENSIONS.items()]
    dist = Distribution({"name": "fdi-audit", "ext_modules": exts, "script_name": "hatch_build.py"})
    cmd = dist.get_command_obj("build_ext")
    cmd.build_lib, cmd.build_temp, cmd.force = out, os.path.join(out, "temp"), True
    cwd = os.getcwd()
    os.chdir(root)  # build_ext takes the sources relative to the project
    try:
        cmd.ensure_finalized()
        cmd.run()
    finally:
        os.chdir(cwd)
    return {name: cmd.get_ext_fullpath(name) for name in EXTENSIONS}


class CustomBuildHook(BuildHookInterface):
    def initialize(self, version: str, build_data: dict) -> None:
        self.tmp = tempfile.mkdtemp(prefix="fdi-audit-build-")
        for name, built in build_extensions(self.root, self.tmp).items():
            relative = name.replace(".", "/") + sysconfig.get_config_var("EXT_SUFFIX")
            target = os.path.join(self.root, *relative.split("/"))
            if version == "editable":
                replace_file(built, target)
                continue
            build_data["force_include"][built] = relative
            try:
                replace_file(built, target)
            except OSError:  # a read-only source tree: only the wheel has the module
                pass
        build_data["pure_python"] = False
        build_data["infer_tag"] = True  # cp311-cp311-linux_x86_64, not py3-none-any

    def finalize(self, version: str, build_data: dict, artifact_path: str) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)
