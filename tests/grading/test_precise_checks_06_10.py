"""Issue #13 for lectures 06-10: every requirement an exercise states is checked by a visible case.

Each row is a gap the review closed: a plausible wrong solution that broke a stated requirement
(the ridge argument, softplus against overflow, the k argument, omega_0 in SIREN's bound, batch
dimensions, the derivative of |g| at 0, ...) and used to pass every visible case, failing only
in the grader's hidden cases (or nowhere). It must now fail a visible case, so the student sees
it in check(); the honest solution next to it, written from the notebook's text, must still get
every case (visible and hidden) right.
"""
import pytest
import torch

import lecture06_solutions as S6
import lecture07_solutions as S7
import lecture08_solutions as S8
from vatutor.exercises import check, get, judge, run_case

GENERATE = S7.GAUSSIAN_CODES + S7.SHAPE_WARP + S7.GENERATE_OCCUPANCY   # the capstone with its two pieces
SIREN = '''
def siren_layer(x, u, bias, first, omega0=30.0):
    n = u.shape[1]
    c = 1 / n if first else (6 / n) ** 0.5 / omega0
    return torch.sin(omega0 * (x @ (c * (2 * u - 1)).T + bias))
'''
EIKONAL = '''
def eikonal_loss(gradients):
    return (torch.linalg.norm(gradients, dim=-1) - 1).abs().mean(-1)
'''
SOFT_MIN = '''
def soft_min(part_sdf, sharpness=100.0):
    m = part_sdf.min(-1, keepdim=True).values
    return m[..., 0] - torch.log(torch.exp(-sharpness * (part_sdf - m)).sum(-1)) / sharpness
'''
SEAM_WEIGHTS = '''
def seam_weights(points, joints, self_ends, neighbour_ends, alpha, beta):
    d = points - joints
    qa, qb = neighbour_ends - joints, self_ends - joints
    r_n = (d * qa).sum(-1) / (qa * qa).sum(-1)
    r_s = (d * qb).sum(-1) / (qb * qb).sum(-1)
    return torch.sigmoid(alpha * (r_n - r_s) + beta)
'''
JOINT_TARGETS_STACKED = '''
def joint_targets(joints, parents):
    eye = torch.eye(len(joints), dtype=joints.dtype)
    kids = [c for c in range(len(joints)) if parents[c] >= 0]
    return (torch.cat([joints, torch.stack([joints[c] for c in kids])]),
            torch.cat([eye, torch.stack([eye[parents[c]] for c in kids])]))
'''
_POP = 'M = torch.einsum("nk,bkij->bnij", w.to(transforms.dtype), transforms[:, :, :3, :3])'

# (exercise, what the wrong solution does, honest source, wrong source)
GAPS = [
    ("06.joint_targets", "torch.stack of an empty list for a single joint", S6.JOINT_TARGETS, JOINT_TARGETS_STACKED),
    ("07.gaussian_codes", "ignores the ridge argument (always 1e-4)", S7.GAUSSIAN_CODES,
     S7.GAUSSIAN_CODES.replace("+ ridge *", "+ 1e-4 *")),
    ("07.gaussian_codes", "no ridge at all", S7.GAUSSIAN_CODES,
     S7.GAUSSIAN_CODES.replace(" + ridge * torch.eye(D, dtype=codes.dtype)", "")),
    ("07.gan_losses", "log(sigmoid) overflows", S7.GAN_LOSSES,
     S7.GAN_LOSSES.replace("sp(-real_logits).mean() + sp(fake_logits).mean()",
                           "-torch.log(torch.sigmoid(real_logits)).mean() - torch.log(1 - torch.sigmoid(fake_logits)).mean()")
     .replace("loss_g = sp(-fake_logits).mean()", "loss_g = -torch.log(torch.sigmoid(fake_logits)).mean()")),
    ("07.gan_losses", "one mean over real and fake together (same shapes only)", S7.GAN_LOSSES,
     S7.GAN_LOSSES.replace("sp(-real_logits).mean() + sp(fake_logits).mean()", "(sp(-real_logits) + sp(fake_logits)).mean()")),
    ("07.generate_occupancy", "ignores the k argument", GENERATE,
     GENERATE.replace("shape_warp(points, shaped_vertices, offsets, k)", "shape_warp(points, shaped_vertices, offsets)")),
    ("08.decode_points", "POP frames: sums the blend over the poses", S8.DECODE_POINTS,
     S8.DECODE_POINTS.replace(_POP, _POP.replace("->bnij", "->nij") + "[None]")),
    ("08.decode_points", "squeezes the weights of a single sample", S8.DECODE_POINTS,
     S8.DECODE_POINTS.replace("# (N, J)", "\n        w = w.squeeze()")),
    ("09.siren_layer", "omega_0 = 30 in the bound whatever omega0", SIREN, SIREN.replace("/ omega0", "/ 30")),
    ("09.siren_layer", "2-D einsum: no leading batch dimension", SIREN,
     SIREN.replace("x @ (c * (2 * u - 1)).T", 'torch.einsum("nk,ok->no", x, c * (2 * u - 1))')),
    ("09.eikonal_loss", "sqrt(g . g): NaN derivative at g = 0", EIKONAL,
     EIKONAL.replace("torch.linalg.norm(gradients, dim=-1)", "(gradients * gradients).sum(-1).sqrt()")),
    ("09.eikonal_loss", "sqrt(g . g + 1e-8): the value at g = 0 moves", EIKONAL,
     EIKONAL.replace("torch.linalg.norm(gradients, dim=-1)", "((gradients * gradients).sum(-1) + 1e-8).sqrt()")),
    ("09.eikonal_loss", "mean over axis 1 instead of the points' axis", EIKONAL, EIKONAL.replace("mean(-1)", "mean(1)")),
    ("10.soft_min", "naive exp(-k f) overflows", SOFT_MIN,
     SOFT_MIN.replace("m = part_sdf.min(-1, keepdim=True).values", "m = torch.zeros_like(part_sdf[..., :1])")),
    ("10.seam_weights", "treats the joint and bone ends as fixed (detached)", SEAM_WEIGHTS,
     SEAM_WEIGHTS.replace("neighbour_ends - joints, self_ends - joints",
                          "(neighbour_ends - joints).detach(), (self_ends - joints).detach()")),
]


def _function(name, source):
    """The exercise's function from ``source``, with the names its cell may use from the notebook."""
    from vatutor.nn import positional_encoding
    from vatutor.pop import nearest_rotation
    ns = {"torch": torch, "positional_encoding": positional_encoding, "nearest_rotation": nearest_rotation}
    if name == "08.decode_points":         # the student's earlier functions of lecture 08
        for earlier in ("08.barycentric_lookup", "08.scale_frames", "08.local_to_world"):
            exec(S8.SOLVED[earlier], ns)
    exec(source, ns)
    return ns[get(name).function]


@pytest.mark.parametrize("name, what, honest, wrong", GAPS, ids=[f"{g[0]}: {g[1]}" for g in GAPS])
def test_wrong_solution_fails_a_visible_case(name, what, honest, wrong):
    report = check(name, _function(name, wrong), quiet=True)
    assert not report.passed, f"{name}: '{what}' passes every visible case\n{report.text()}"
    assert report.points < check(name, _function(name, honest), quiet=True).points


HONEST = sorted({(g[0], g[2]) for g in GAPS})


@pytest.mark.parametrize("name, honest", HONEST, ids=[h[0] for h in HONEST])
def test_honest_solution_gets_every_case(name, honest):
    ex = get(name)
    fn = _function(name, honest)
    for case in ex.all_cases(hidden=True):
        verdict = judge(ex, case, run_case(fn, case), run_case(ex.reference, case))
        assert verdict.passed, (name, case.name, verdict.message)
