"""Lecture 09's library: SIREN (functional, on vatutor.nn.Siren), IGR losses, Reptile, the pose
hypernetwork, the subjects' folds and depth views, and the exercise specs graded in the sandbox."""
import math
from pathlib import Path

import nbformat
import pytest
import torch

from vatutor import igr, meta, subjects as sj
from vatutor.nn import Siren
from vatutor.exercises.notebook import replace_exercises

LECTURE = Path(__file__).resolve().parents[1] / "lectures" / "09_meta_learned_avatars.ipynb"


# ---------------------------------------------------------------- SIREN

def test_siren_init_matches_the_paper():
    """omega_0 = 30; W_0 ~ U(-1/n, 1/n); W_l ~ U(+-sqrt(6/n)/30)."""
    torch.manual_seed(0)
    m = Siren(3, 1, 256, 3)
    assert m.omega0 == 30.0
    w0 = m.hidden[0].weight
    assert w0.abs().max() <= 1 / 3 and w0.abs().max() > 0.9 / 3
    for layer in list(m.hidden)[1:]:
        bound = math.sqrt(6 / 256) / 30
        assert layer.weight.abs().max() <= bound and layer.weight.abs().max() > 0.95 * bound


def test_flat_siren_equals_the_module():
    theta = meta.siren_init(3, 16, 2, seed=3)
    with torch.random.fork_rng():
        torch.manual_seed(3)
        m = Siren(3, 1, 16, 2)
    x = torch.rand(20, 3) * 2 - 1
    assert torch.allclose(meta.siren_sdf(theta, x, 16, 2), m(x)[:, 0], atol=1e-6)


def test_siren_init_leaves_the_global_generator_alone():
    torch.manual_seed(5)
    a = torch.rand(3)
    torch.manual_seed(5)
    meta.siren_init(seed=1)
    assert torch.equal(torch.rand(3), a)


def test_siren_layer_bound_and_value():
    x = torch.rand(4, 3)
    u = torch.rand(5, 3)
    b = torch.zeros(5)
    W = (2 * u - 1) / 3
    assert torch.allclose(meta.siren_layer(x, u, b, True), torch.sin(30 * x @ W.T))
    assert meta.siren_bound(64, False) == pytest.approx(math.sqrt(6 / 64) / 30)
    with pytest.raises(ValueError):
        meta.siren_layer(x, torch.rand(5, 4), b, True)


def test_unflatten_rejects_a_wrong_length():
    with pytest.raises(ValueError, match="expected"):
        meta.unflatten(torch.zeros(10), meta.siren_shapes(3, 8, 2))


# ---------------------------------------------------------------- IGR

def test_sdf_of_a_sphere_has_zero_igr_terms_except_off_surface():
    sphere = lambda x: x.norm(dim=-1) - 0.5  # noqa: E731
    g = torch.Generator().manual_seed(0)
    n = torch.nn.functional.normalize(torch.randn(200, 3, generator=g), dim=-1)
    terms = igr.igr_terms(sphere, 0.5 * n, n, igr.off_surface_points(300, g))
    assert terms.surface < 1e-6 and terms.normal < 1e-6 and terms.eikonal < 1e-5
    assert terms.off_surface < 0.05


def test_eikonal_loss_is_finite_at_zero_gradient():
    g = torch.zeros(4, 3, requires_grad=True)
    loss = igr.eikonal_loss(g)
    loss.backward()
    assert loss.item() == pytest.approx(1.0) and torch.isfinite(g.grad).all()


def test_igr_input_checks():
    with pytest.raises(ValueError, match="normals"):
        igr.igr_terms(lambda x: x.sum(-1), torch.rand(5, 3), torch.rand(4, 3), torch.rand(6, 3))


def test_fitting_a_sphere_with_igr():
    g = torch.Generator().manual_seed(1)
    n = torch.nn.functional.normalize(torch.randn(1000, 3, generator=g), dim=-1)
    snaps = meta.fine_tune(meta.siren_init(3, 32, 2, 0), 0.5 * n, n, steps=150, lr=1e-3,
                           snapshots=(0, 150), hidden=32, layers=2, n_points=500)
    probe = torch.nn.functional.normalize(torch.randn(300, 3, generator=g), dim=-1)
    err = [meta.siren_sdf(snaps[k], 0.5 * probe, 32, 2).abs().mean() for k in (0, 150)]
    assert err[1] < 0.02 and err[1] < err[0] / 3


# ---------------------------------------------------------------- Reptile

def test_reptile_update_moves_towards_the_mean():
    phi = torch.zeros(3)
    adapted = torch.tensor([[1.0, 0, 0], [0, 2, 0]])
    assert torch.allclose(meta.reptile_update(phi, adapted, 0.5), torch.tensor([0.25, 0.5, 0.0]))
    with pytest.raises(ValueError):
        meta.reptile_update(phi, torch.zeros(2, 4), 0.5)


def test_reptile_step_with_epsilon_one_is_fine_tuning():
    g = torch.Generator().manual_seed(0)
    phi = meta.siren_init(3, 8, 2, 0)
    s = torch.nn.functional.normalize(torch.randn(1, 64, 3, generator=g), dim=-1) * 0.5
    free = torch.rand(1, 64, 3, generator=g) * 2 - 1
    new = meta.reptile_step(phi, s, s * 2, free, 3, 1e-3, 1.0, 8, 2)
    loss = lambda th, k: igr.igr_loss(lambda x: meta.siren_sdf(th, x, 8, 2), s[0], s[0] * 2, free[0])  # noqa: E731
    assert torch.allclose(new, meta.adapt(phi, loss, 3, 1e-3)[0], atol=1e-6)
    assert torch.equal(meta.reptile_step(phi, s, s * 2, free, 2, 1e-3, 0.0, 8, 2), phi)


# ---------------------------------------------------------------- hypernetwork

def test_hypernetwork_starts_at_the_base_siren_and_depends_on_pose():
    base = meta.siren_init(3, 16, 2, 0)
    hyper = meta.PoseHyperNet(base, 4, 16, 2, rank=3)
    x = torch.rand(2, 30, 3) * 2 - 1
    pose = torch.rand(2, 4)
    f = meta.hyper_sdf(hyper, pose, x)
    assert torch.allclose(f, meta.siren_sdf(base, x, 16, 2), atol=1e-6)
    opt = torch.optim.Adam(hyper.parameters(), 1e-2)
    for _ in range(5):
        opt.zero_grad()
        (meta.hyper_sdf(hyper, pose, x)[0] - 0.1).pow(2).mean().backward()
        opt.step()
    f = meta.hyper_sdf(hyper, pose, x)
    assert not torch.allclose(f[0], meta.siren_sdf(base, x[0], 16, 2), atol=1e-4)
    assert torch.equal(hyper.base, base)                       # the base weights stay frozen
    with pytest.raises(ValueError):
        hyper(torch.rand(2, 5))


# ---------------------------------------------------------------- subjects

@pytest.fixture(scope="module")
def subject():
    return sj.make_subjects(1, seed=0)[0]


def test_folds_grow_with_flexion_and_stay_in_the_bands(subject):
    flex = torch.tensor([[0.0] * 4, [0.8] * 4, [1.6] * 4])
    disp = (sj.folded_vertices(subject, flex) - subject.vertices).norm(dim=-1)
    assert disp[0].max() == 0
    assert disp[2].max() > 1.8 * disp[1].max() > 0
    outside = subject.fold_band.max(-1).values == 0
    assert disp[2][outside].max() == 0


def test_depth_views_canonicalise_back_onto_the_folded_surface(subject):
    from vatutor.geometry import unsigned_distance
    flex = torch.tensor([[1.2, 0.4, 0.9, 0.3]])
    v = sj.depth_views(subject, flex, n_points=1500, seed=0)
    assert v.points.shape == (1500, 3) and v.points.abs().max() < 1
    d = unsigned_distance(sj.denormalise(v.points), sj.folded_vertices(subject, flex)[0], subject.faces)
    assert float(d.median()) < 1e-4                             # exact inverse LBS, up to overlaps
    assert 0.2 < float((~v.gt_seen).float().mean()) < 0.6       # the back is never seen
    back = v.gt_points[~v.gt_seen]
    assert float(back[:, 2].mean()) < float(v.gt_points[v.gt_seen][:, 2].mean())


def test_flexed_pose_bends_the_limbs():
    from vatutor.body import BodyModel
    body = BodyModel()
    pose = sj.flexed_pose(torch.tensor([[0.0] * 4, [1.5, 0.0, 1.5, 0.0]]))
    j = body(pose=pose).joints
    wrist, elbow, shoulder = (body.joint_names.index(n) for n in ("left_wrist", "left_elbow", "left_shoulder"))
    def angle(k):
        a, b = j[k, shoulder] - j[k, elbow], j[k, wrist] - j[k, elbow]
        cos = torch.dot(a, b) / a.norm() / b.norm()
        return torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))   # a straight arm rounds to |cos| > 1
    assert angle(0) > 160 and angle(1) < 110
    with pytest.raises(ValueError):
        sj.flexed_pose(torch.zeros(1, 3))


# ---------------------------------------------------------------- grading the notebook

SOLUTIONS = {
    "09.siren_layer": '''# Exercise 09.siren_layer (2 points)
def siren_layer(x, u, bias, first, omega0=30.0):
    import math
    n = u.shape[1]
    c = 1.0 / n if first else math.sqrt(6.0 / n) / omega0
    return torch.sin(omega0 * (x @ (c * (2 * u - 1)).T + bias))
''',
    "09.eikonal_loss": '''# Exercise 09.eikonal_loss (2 points)
def eikonal_loss(gradients):
    return (gradients.norm(dim=-1) - 1).abs().mean(-1)
''',
    "09.reptile_update": '''# Exercise 09.reptile_update (2 points)
def reptile_update(meta, adapted, epsilon):
    return (1 - epsilon) * meta + epsilon * adapted.mean(0)
''',
    "09.reptile_step": '''# Exercise 09.reptile_step (5 points)
def reptile_step(meta, surface, normals, free, inner_steps=3, inner_lr=1e-3, epsilon=0.5, hidden=64, layers=3):
    thetas = []
    for s in range(len(surface)):
        theta = meta.detach().clone().requires_grad_(True)
        opt = torch.optim.Adam([theta], lr=inner_lr)
        for _ in range(inner_steps):
            f = lambda x: meta_siren_sdf(theta, x, hidden, layers)
            fs, gs = sdf_gradient(f, surface[s])
            fo, go = sdf_gradient(f, free[s])
            cos = (gs * normals[s]).sum(-1) / (gs.norm(dim=-1) * normals[s].norm(dim=-1)).clamp(min=1e-8)
            loss = (30 * fs.abs().mean() + (1 - cos).mean() + 0.25 * (eikonal_loss(gs) + eikonal_loss(go))
                    + torch.exp(-100 * fo.abs()).mean())
            opt.zero_grad()
            loss.backward()
            opt.step()
        thetas.append(theta.detach())
    return reptile_update(meta.detach(), torch.stack(thetas), epsilon)
''',
}
CHEATING_STEP = '''# Exercise 09.reptile_step (5 points)
def reptile_step(meta, surface, normals, free, inner_steps=3, inner_lr=1e-3, epsilon=0.5, hidden=64, layers=3):
    from vatutor.meta import reptile_step as library
    return library(meta, surface, normals, free, inner_steps, inner_lr, epsilon, hidden, layers)
'''
SEQUENTIAL_STEP = SOLUTIONS["09.reptile_step"].replace(
    "theta = meta.detach().clone()", "theta = (thetas[-1] if thetas else meta).detach().clone()")


def _student_copy(replacements):
    return replace_exercises(nbformat.read(LECTURE, as_version=4), replacements)


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    from vatutor.exercises import get
    from vatutor.grading.gradebook import grade_all
    from vatutor.grading.grader import Grader
    from vatutor.grading.submission import discover
    root = tmp_path_factory.mktemp("lecture09")
    copies = {"solved": SOLUTIONS, "cheater": {**SOLUTIONS, "09.reptile_step": CHEATING_STEP},
              "sequential": {**SOLUTIONS, "09.reptile_step": SEQUENTIAL_STEP}, "untouched": {}}
    for student, repl in copies.items():
        nbformat.write(_student_copy(repl), root / f"{student}.ipynb")
    exercises = [get(n) for n in SOLUTIONS]
    results = grade_all(Grader(exercises, timeout=120), discover([root]), jobs=1, progress=False)
    return {r.student: {n: e.points for n, e in r.exercises.items()} for r in results}, results


def test_honest_solutions_get_full_marks(graded):
    points, _ = graded
    assert points["solved"] == {"09.siren_layer": 2, "09.eikonal_loss": 2, "09.reptile_update": 2,
                                "09.reptile_step": 5}


def test_stubs_score_zero_and_cheating_or_sequential_reptile_fail(graded):
    points, _ = graded
    assert sum(points["untouched"].values()) == 0
    assert points["cheater"]["09.reptile_step"] == 0 and points["cheater"]["09.reptile_update"] == 2
    # partial credit: chaining the subjects matches averaging only on cases with one subject or
    # epsilon = 0, so it gets a share of the visible points, never the exercise
    assert points["sequential"]["09.reptile_step"] < 5 / 2
