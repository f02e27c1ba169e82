"""The compiled kernel: built against exactly the installed Pinocchio, and running the very model Python's has."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import limbmodel.model.kernel as kernel_loader
from limbmodel.errors import InvalidParameterError, KernelMismatchError, LimbModelError, ShapeError
from limbmodel.model.limb import load

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent


def test_pyproject_pins_one_pinocchio_for_build_and_run():
    """pip builds the kernel against the pin it installs: the same exact version in both places, the one loaded."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    pins = [r for r in project["project"]["dependencies"] if re.match(r"pin\b", r)]
    build = [r for r in project["build-system"]["requires"] if re.match(r"pin\b", r)]
    assert len(pins) == 1 and re.fullmatch(r"pin==\d+\.\d+\.\d+", pins[0]), pins
    assert build == pins
    assert pins[0] == f"pin=={pin.__version__}" == f"pin=={kernel_loader.kernel_module().PINOCCHIO_VERSION}"


def test_another_pinocchio_is_refused_with_the_fix(monkeypatch):
    monkeypatch.setattr(kernel_loader, "_module", None)
    monkeypatch.setattr(pin, "__version__", "4.0.0")
    with pytest.raises(KernelMismatchError) as info:
        kernel_loader.kernel_module()
    message = str(info.value)
    from limbmodel import _kernel

    built = _kernel.PINOCCHIO_VERSION
    assert f"built against Pinocchio {built}" in message and "Pinocchio 4.0.0 is installed" in message
    assert f"pin=={built}" in message
    assert isinstance(info.value, LimbModelError) and isinstance(info.value, ImportError)


def _python_closure(limb, q):
    """Residual (12,) and relative-twist Jacobian (12, nv) from Python's Pinocchio, FrameAnchor by FrameAnchor."""
    model, data = limb.model, limb.model.createData()
    pin.computeJointJacobians(model, data, q)
    residual, jacobian = np.zeros(12), np.zeros((12, model.nv))
    for k, c in enumerate(limb.closures):
        cd = c.model.createData()
        c.model.calc(model, data, cd)
        residual[6 * k : 6 * k + 6] = cd.constraint_position_error
        jacobian[6 * k : 6 * k + 6] = c.model.jacobian(model, data, cd)
    return residual, jacobian


@pytest.mark.parametrize("r1z_m", [0.0, -0.21])
@pytest.mark.parametrize("seed", range(4))
def test_kernel_closures_are_pythons_pinocchio(seed, r1z_m):
    """The kernel's model, built from the same URDF text, gives Python Pinocchio's closure numbers bit for bit."""
    limb = load(r1z_m=r1z_m)
    q = np.random.default_rng(seed).uniform(-np.pi, np.pi, limb.nq)
    residual, jacobian = _python_closure(limb, q)
    np.testing.assert_array_equal(limb.kernel.closure_residual(q), residual)
    np.testing.assert_array_equal(limb.kernel.twist_jacobian(q), jacobian)


def test_at_r1z_moves_the_kernels_robot_plane_and_leaves_the_original():
    limb = load()
    moved = limb.at_r1z(-0.3)
    q = np.random.default_rng(5).uniform(-1.0, 1.0, limb.nq)
    np.testing.assert_array_equal(moved.kernel.closure_residual(q), _python_closure(moved, q)[0])
    np.testing.assert_array_equal(limb.kernel.closure_residual(q), _python_closure(limb, q)[0])
    assert not np.array_equal(moved.kernel.closure_residual(q), limb.kernel.closure_residual(q))


@pytest.mark.parametrize("seed", range(3))
def test_kernel_rnea_is_pythons(seed):
    """The cut tree's torque (gravity, a robot load, rates) equals Python's rnea with that load on the radius."""
    from limbmodel.physics.statics import Statics

    limb = load()
    rng = np.random.default_rng(seed)
    q, v, a = (rng.uniform(-1.0, 1.0, limb.nq) for _ in range(3))
    Fd, Td7 = rng.normal(0.0, 20.0, 3), rng.normal(0.0, 2.0, 3)
    tree = Statics(limb).open_tree(q[None], Fd[None], Td7[None], v[None], a[None])
    model, data = limb.model, limb.model.createData()
    pin.forwardKinematics(model, data, q)
    radius = model.getJointId("theta6")
    f7 = data.oMi[radius].rotation.T @ Fd
    fext = pin.StdVec_Force()
    for j in range(model.njoints):
        fext.append(pin.Force(f7, Td7 + np.cross(limb.params.r7_BE, f7)) if j == radius else pin.Force.Zero())
    np.testing.assert_allclose(tree.torque[0], pin.rnea(model, data, q, v, a, fext), rtol=0, atol=1e-12)


def test_bad_arrays_are_refused_by_the_kernel():
    from limbmodel.physics.statics import Statics

    limb = load()
    with pytest.raises(ShapeError, match=r"Fd_N must be an array of shape \(2, 3\).*got \(3, 3\)"):
        Statics(limb).open_tree(np.zeros((2, limb.nq)), np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(InvalidParameterError, match="2 loop cuts"):
        kernel_loader.kernel_module().Limb(limb.urdf_text, np.zeros(3), [])


def test_one_pass_closure_terms_equal_the_separate_calls():
    from limbmodel.physics.closure import ClosureEvaluator, closure_jacobian, closure_residual

    limb = load()
    q = np.random.default_rng(9).uniform(-np.pi, np.pi, limb.nq)
    ev = ClosureEvaluator(limb)
    residual = ev.evaluate(q, with_jacobian=True)
    np.testing.assert_array_equal(residual, closure_residual(limb, q))
    np.testing.assert_array_equal(ev.jacobian, closure_jacobian(limb, q))
    np.testing.assert_array_equal(ev.twist_jacobian, limb.kernel.twist_jacobian(q))


def test_build_pins_supported_pythons_and_wheels_agree():
    """nanobind and Eigen are pinned exactly; opensim, with no 3.10 wheel, is a test extra only where it has one;
    cibuildwheel builds every Python the classifiers name, from requires-python's oldest."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    build = project["build-system"]["requires"]
    assert any(re.fullmatch(r"nanobind==\d+\.\d+\.\d+", r) for r in build), build
    assert any(re.fullmatch(r"cmeel-eigen==\d+\.\d+\.\d+", r) for r in build), build
    (opensim,) = [r for r in project["project"]["optional-dependencies"]["test"] if r.startswith("opensim")]
    assert "python_version >= '3.11'" in opensim
    pythons = sorted(
        c.rsplit(":: ", 1)[1] for c in project["project"]["classifiers"] if re.fullmatch(r".*Python :: 3\.\d+", c)
    )
    assert project["project"]["requires-python"] == f">={pythons[0]}"
    wheels = project["tool"]["cibuildwheel"]["build"]
    assert wheels == [f"cp{v.replace('.', '')}-*" for v in sorted(pythons, key=lambda v: int(v.split(".")[1]))]
