"""The structured Jacobian and Hessian against CasADi's own derivatives of the flat NLP."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from fittsctl.ocp.formulations import FeedbackFormulation, OpenLoopFormulation
from fittsctl.ocp.structure import StructuredDerivatives
from fittsctl.ocp.transcription import TrapezoidalTranscription

INTERVALS = 8


def flat_derivatives(nlp: dict) -> tuple[ca.Function, ca.Function]:
    """The reference: CasADi's Jacobian and upper-triangular Hessian of the whole flat NLP."""
    x, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
    hessian = ca.triu(ca.hessian(lam_f * f + ca.dot(lam_g, g), x)[0])
    return (ca.Function("flat_jacobian", [x, p], [g, ca.jacobian(g, x)]),
            ca.Function("flat_hessian", [x, p, lam_f, lam_g], [hessian]))


def assert_same_derivatives(transcription: TrapezoidalTranscription, structure: StructuredDerivatives, seed: int) -> None:
    jacobian, hessian = flat_derivatives(transcription.nlp)
    functions = structure.nlp_functions()
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.2, 1.2, transcription.n_variables)
    p = rng.uniform(0.2, 1.2, transcription.nlp["p"].numel())
    lam_g = rng.normal(size=transcription.n_constraints)
    expected_g, expected_jacobian = jacobian(x, p)
    g, structured_jacobian = functions["jac_g"](x, p)
    np.testing.assert_allclose(np.array(g), np.array(expected_g), rtol=1e-12, atol=1e-12)
    for expected, structured in ((expected_jacobian, structured_jacobian),
                                 (hessian(x, p, 0.7, lam_g), functions["hess_lag"](x, p, 0.7, lam_g))):
        expected, structured = ca.DM(expected), ca.DM(structured)
        scale = float(ca.mmax(ca.fabs(expected)))
        np.testing.assert_allclose(np.array(ca.densify(structured)), np.array(ca.densify(expected)), rtol=0, atol=1e-12 * scale)
        # no spurious nonzeros: every structural entry of the structured matrix is one of CasADi's
        assert set(zip(*structured.sparsity().get_triplet())) <= set(zip(*expected.sparsity().get_triplet()))


@pytest.mark.parametrize("formulation", ["open-loop", "feedback"])
def test_structured_derivatives_equal_the_flat_nlps(arm, reach_task, formulation):
    types = {"open-loop": OpenLoopFormulation, "feedback": FeedbackFormulation}
    transcription = TrapezoidalTranscription(arm, INTERVALS, types[formulation].for_task(arm, reach_task))
    structure = StructuredDerivatives(transcription)
    interval, point = structure.templates
    # the first interval starts from the parameter P_0, unlike the others: it stays in the flat remainder
    assert interval.per == "interval" and interval.chunks == INTERVALS - 1
    assert interval.rows[0, 0] == transcription.constraint_slices["dynamics"].start + 4
    # the open-loop effort terms are alike at every point; the feedback's first depends on P_0 too
    assert point.per == "point" and point.chunks == INTERVALS + 1 - (formulation == "feedback")
    assert_same_derivatives(transcription, structure, seed=1)


class _UnevenFormulation(OpenLoopFormulation):
    """The open-loop plan with a per-interval constraint whose chunks look alike but are not: each is
    weighted by its index, so only the value check can tell them apart."""

    def declare(self, nlp: TrapezoidalTranscription) -> None:
        super().declare(nlp)
        uneven = ca.vertcat(*((j + 1) * nlp.states[0, j] * nlp.states[1, j + 1] for j in range(nlp.intervals)))
        nlp.path_constraint("uneven", uneven, -np.inf, np.inf, per="interval")


def test_chunks_that_only_look_alike_are_left_to_the_flat_remainder(arm, reach_task):
    transcription = TrapezoidalTranscription(arm, INTERVALS, _UnevenFormulation.for_task(arm, reach_task))
    structure = StructuredDerivatives(transcription)
    assert [template.per for template in structure.templates] == ["point"]
    assert structure.remainder_rows.size >= transcription.constraint_slices["uneven"].stop - transcription.constraint_slices["dynamics"].start
    assert_same_derivatives(transcription, structure, seed=2)


def test_a_movement_too_short_to_repeat_leaves_its_constraints_flat(arm, reach_task):
    transcription = TrapezoidalTranscription(arm, 2, OpenLoopFormulation.for_task(arm, reach_task))
    structure = StructuredDerivatives(transcription)
    # two intervals are too few to find a stride: only the open-loop effort (three points, no rows) is mapped
    assert [template.per for template in structure.templates] == ["point"]
    assert structure.remainder_rows.size == transcription.n_constraints
    assert_same_derivatives(transcription, structure, seed=3)


def test_with_the_limited_memory_hessian_only_the_jacobian_is_structured(arm, reach_task):
    transcription = TrapezoidalTranscription(arm, INTERVALS, OpenLoopFormulation.for_task(arm, reach_task))
    structure = StructuredDerivatives(transcription, exact_hessian=False)
    functions = structure.nlp_functions()
    assert set(functions) == {"jac_g"} and structure.mapped_names() == ["interval_jacobian_map"]
    jacobian, _ = flat_derivatives(transcription.nlp)
    rng = np.random.default_rng(4)
    x, p = rng.uniform(0.2, 1.2, transcription.n_variables), rng.uniform(0.2, 1.2, transcription.nlp["p"].numel())
    np.testing.assert_allclose(np.array(ca.densify(functions["jac_g"](x, p)[1])), np.array(ca.densify(jacobian(x, p)[1])),
                               rtol=1e-12, atol=1e-12)
