"""Property-based checks of the element operators on random tetrahedra."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from core.mesh import tet_signed_volumes
from core.operators import tet_cotangent_stiffness, tet_mass

coords = arrays(np.float64, (4, 3), elements=st.floats(-10, 10, allow_nan=False, width=64))


@settings(max_examples=200, deadline=None)
@given(coords)
def test_single_tet_stiffness_is_the_p1_gram_of_gradients(v):
    t = np.array([[0, 1, 2, 3]])
    vol = abs(tet_signed_volumes(v, t)[0])
    scale = np.ptp(v, axis=0).max()
    if scale < 1e-3 or vol < 1e-3 * scale**3:
        return  # near-degenerate: the operator rejects these through check_elements()
    S = tet_cotangent_stiffness(v, t).toarray()
    J = (v[1:] - v[0]).T
    g = np.linalg.inv(J)
    grads = np.vstack([-g.sum(axis=0), g])
    assert np.allclose(S, vol * grads @ grads.T, rtol=1e-8, atol=1e-10 * np.abs(S).max())
    assert np.allclose(S.sum(axis=1), 0, atol=1e-9 * np.abs(S).max())
    assert np.linalg.eigvalsh(S).min() > -1e-9 * np.abs(S).max()
    assert np.isclose(tet_mass(v, t).sum(), vol, rtol=1e-12)
