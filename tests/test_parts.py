"""Tests of vatutor.parts (lecture 04): the functional core against brute force, the
models' structure, the data, and the direction of the lecture's claims."""
import numpy as np
import pytest
import torch

from vatutor import parts
from vatutor.experiments import lecture04 as E4
from vatutor.body import BodyModel, load, rodrigues
from vatutor.exercises import check
from vatutor.exercises import lecture04 as spec
from vatutor.geometry import inside_mesh
from vatutor.poses import split


def _rigid(B, J, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    T = torch.zeros(B, J, 4, 4, dtype=dtype)
    T[..., :3, :3] = rodrigues(torch.randn(B, J, 3, generator=g, dtype=dtype))
    T[..., :3, 3] = torch.randn(B, J, 3, generator=g, dtype=dtype)
    T[..., 3, 3] = 1
    return T


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """The part networks are small batched matmuls: extra threads only contend (pytest -n 2)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def body():
    return BodyModel()


# ---------------------------------------------------------------- functional core

def test_to_bone_frames_matches_matrix_inverse():
    T = _rigid(2, 5, 0)
    p = torch.randn(2, 7, 3, dtype=torch.float64)
    got = parts.to_bone_frames(p, T)
    inv = torch.linalg.inv(T)                                            # general inverse
    ph = torch.cat([p, torch.ones(2, 7, 1, dtype=p.dtype)], -1)
    for b in range(2):
        for j in range(5):
            want = (inv[b, j] @ ph[b].T).T[:, :3]
            assert torch.allclose(got[b, :, j], want, atol=1e-10)


def test_to_bone_frames_of_posed_vertices_is_rest_for_rigid_parts(body):
    # a vertex skinned entirely to bone b goes back to its rest position in frame b
    w = body.lbs_weights
    rigid = torch.nonzero(w.max(1).values > 0.999)[:, 0][:200]
    out = body(pose=split("test_ood", 2))
    frames = parts.to_bone_frames(out.vertices[:, rigid], out.transforms)
    own = w[rigid].argmax(1)
    back = frames[:, torch.arange(len(rigid)), own]
    assert torch.allclose(back, body.v_template[rigid].expand(2, -1, -1), atol=2e-4)


def test_root_in_bone_frames(body):
    out = body(pose=split("train", 3))
    code = parts.root_in_bone_frames(out.transforms, body.j_template[0])
    root = out.joints[:, 0]                                              # posed root joint
    inv = torch.linalg.inv(out.transforms.double())
    want = (inv[..., :3, :3] @ root[:, None, :, None].double())[..., 0] + inv[..., :3, 3]
    assert torch.allclose(code.double(), want, atol=1e-5)
    rest = parts.root_in_bone_frames(torch.eye(4).expand(1, 24, 4, 4), body.j_template[0])
    assert torch.allclose(rest, body.j_template[0].expand(1, 24, 3))


def test_max_composition_against_numpy_and_ties():
    o = torch.rand(3, 11, 6, generator=torch.Generator().manual_seed(1))
    occ, part = parts.max_composition(o)
    assert np.allclose(occ.numpy(), o.numpy().max(-1))
    assert (part.numpy() == o.numpy().argmax(-1)).all()
    occ, part = parts.max_composition(torch.tensor([[0.0, 1.0, 1.0], [0.2, 0.2, 0.1]]))
    assert part.tolist() == [1, 0]                                       # first index on ties
    x = o.clone().requires_grad_(True)
    parts.max_composition(x)[0].sum().backward()
    assert torch.equal(x.grad.sum(-1), torch.ones(3, 11))                # only the winner
    with pytest.raises(ValueError, match="part_occupancy"):
        parts.max_composition(torch.zeros(4, 0))


def test_softmax_blend_brute_force_and_limits():
    o = torch.rand(5, 24, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    got = parts.softmax_blend(o)
    e = np.exp(5 * o.numpy())
    want = (e * o.numpy()).sum(-1) / e.sum(-1)
    assert np.allclose(got.numpy(), want)
    assert (got <= o.max(-1).values + 1e-12).all()
    assert torch.allclose(parts.softmax_blend(o, 2000.0), o.max(-1).values, atol=1e-3)
    one_hot = torch.zeros(1, 24, dtype=torch.float64)
    one_hot[0, 3] = 1
    assert float(parts.softmax_blend(one_hot)) == pytest.approx(np.exp(5) / (np.exp(5) + 23))
    with pytest.raises(ValueError, match="sharpness"):
        parts.softmax_blend(o, 0.0)


def test_part_boxes_and_inside_boxes(body):
    labels = torch.as_tensor(load().part_labels)
    boxes = parts.part_boxes(body.v_template, labels, 24)
    v = body.v_template.numpy()
    for k in (0, 6, 15, 20):
        lo, hi = v[labels == k].min(0), v[labels == k].max(0)
        c, h = (lo + hi) / 2, (hi - lo) / 2
        assert np.allclose(boxes[k, 0], c - 1.125 * h, atol=1e-6)
        assert np.allclose(boxes[k, 1], c + 1.125 * h, atol=1e-6)
    g = torch.Generator().manual_seed(3)
    x = torch.randn(50, 24, 3, generator=g) * 0.5
    got = parts.inside_boxes(x, boxes)
    want = [[all(boxes[k, 0, d] <= x[i, k, d] <= boxes[k, 1, d] for d in range(3)) for k in range(24)]
            for i in range(50)]
    assert got.tolist() == want
    # every rest vertex lies in its own part's box
    own = parts.inside_boxes(body.v_template[:, None].expand(-1, 24, 3), boxes)
    assert own[torch.arange(len(labels)), labels].all()
    with pytest.raises(ValueError, match="labels"):
        parts.part_boxes(torch.randn(4, 3), torch.tensor([0, 0, 2, 2]), 3)  # part 1 empty


def test_neighbours(body):
    near = parts.neighbours(body.parents)
    names = body.joint_names
    pelvis = sorted(names[k] for k in near[0])
    assert pelvis == sorted(["left_hip", "right_hip", "spine1"])
    elbow = names.index("left_elbow")
    assert sorted(names[k] for k in near[elbow]) == ["left_shoulder", "left_wrist"]
    for k, ns in enumerate(near):                                        # symmetric relation
        assert all(k in near[n] for n in ns)


# ---------------------------------------------------------------- networks

def test_part_networks_equal_a_loop_of_linear_layers():
    torch.manual_seed(0)
    nets = parts.PartNetworks(5, 7, hidden=8, layers=2)
    x = torch.randn(5, 13, 7)
    got = nets(x)
    for k in range(5):
        h = x[k]
        for i, (W, a) in enumerate(zip(nets.weights, nets.biases)):
            h = h @ W[k] + a[k, 0]
            h = torch.relu(h) if i < 2 else h
        assert torch.allclose(got[k], h[:, 0], atol=1e-6)
    with pytest.raises(ValueError, match="x"):
        nets(torch.randn(4, 13, 7))


@pytest.mark.parametrize("kind", ["U", "R", "D", "C"])
def test_models_shapes_and_range(body, kind):
    m = parts.make_model(kind, body, seed=0)
    out = body(pose=split("test_in", 2))
    p = out.vertices[:, ::500] + 0.01
    occ = m(p, out.transforms)
    assert occ.shape == p.shape[:2] and ((occ >= 0) & (occ <= 1)).all()
    with pytest.raises(ValueError, match="points"):
        m(p[0], out.transforms)
    with pytest.raises(ValueError, match="transforms"):
        m(p, out.transforms[:, :5])


def test_boxed_parts_packed_equals_dense_and_is_empty_outside_boxes(body):
    m = parts.make_model("C", body, seed=0)
    with torch.no_grad():
        for w in m.nets.parameters():
            w.normal_(0, 0.5)
        m.projection.normal_(0, 1)
    out = body(pose=split("test_ood", 2))
    p = out.vertices[:, ::40] + 0.03 * torch.randn(2, 334, 3, generator=torch.Generator().manual_seed(4))
    packed = m.part_occupancy(p, out.transforms)
    inside = parts.inside_boxes(parts.to_bone_frames(p, out.transforms), m.boxes)
    dense = torch.sigmoid(m.part_logits(p, out.transforms)) * inside
    assert torch.allclose(packed, dense, atol=1e-6)
    assert (packed[~inside] == 0).all()
    g1 = torch.autograd.grad(packed.sum(), m.nets.weights[0])[0]
    g2 = torch.autograd.grad(dense.sum(), m.nets.weights[0])[0]
    assert torch.allclose(g1, g2, atol=1e-5)


def test_deformable_starts_as_rigid_code_and_sees_the_pose(body):
    m = parts.make_model("D", body, seed=0)
    rest = torch.eye(4).expand(1, 24, 4, 4)
    assert torch.allclose(m.pose_code(rest), torch.zeros(1, 24, 3), atol=1e-6)
    out = body(pose=split("test_ood", 1))
    with torch.no_grad():
        m.projection.normal_(0, 1)
    z = m.part_code(out.transforms)
    assert z.shape == (1, 24, 4) and z.abs().max() > 1e-3


# ---------------------------------------------------------------- data and training

def test_occupancy_dataset_labels(body):
    from scipy.spatial import cKDTree
    d = parts.occupancy_dataset(split("train", 2), n_uniform=300, n_near=300, seed=5, body=body)
    assert d.points.shape == (2, 600, 3) and d.transforms.shape == (2, 24, 4, 4)
    for i in range(2):
        assert torch.equal(d.occupancy[i].bool(), inside_mesh(d.points[i], d.vertices[i], body.faces))
        nearest = cKDTree(d.vertices[i].numpy()).query(d.points[i].numpy())[1]
        assert (d.part[i].numpy() == load().part_labels[nearest]).all()
    assert 0.1 < float(d.occupancy.mean()) < 0.9


def test_training_lowers_the_loss(body):
    d = parts.occupancy_dataset(split("train", 2), n_uniform=500, n_near=1000, seed=6, body=body)
    m = parts.make_model("R", body, seed=0)
    losses = parts.train_occupancy(m, d, steps=100, poses_per_step=2, points_per_pose=256, aux_vertices=32,
                                   progress=False, dense_parts=10.0)
    assert np.mean(losses[-10:]) < 0.75 * np.mean(losses[:10])


def test_joint_bands_partition_by_distance(body):
    ev = parts.evaluation_set(split("test_in", 1), 500, seed=7, body=body)

    class Inside(torch.nn.Module):       # the truth as a "model": zero error in every band
        def forward(self, p, T):
            return inside_mesh(p[0], ev.vertices[0], body.faces)[None].float()

    row = E4.joint_band_table({"truth": Inside()}, ev)["truth"]
    assert row["error_joints"] == 0 and row["error_away"] == 0
    ids = [body.joint_names.index(j) for j in parts.LIMB_JOINTS]
    d = torch.cdist(ev.near[0].double(), ev.joints[0, ids].double()).min(-1).values
    assert row["points_joints"] == int((d < 0.08).sum()) and row["points_away"] == int((d > 0.16).sum())


# ---------------------------------------------------------------- exercises

def test_exercise_references_pass():
    for ex in spec.EXERCISES:
        assert check(ex.name, ex.reference, quiet=True).passed, ex.name


def test_exercise_checks_catch_mistakes():
    wrong_frames = lambda p, T: torch.einsum("bjik,bnk->bnji", T[..., :3, :3], p) + T[:, None, :, :3, 3]  # noqa: E731
    assert not check("04.to_bone_frames", wrong_frames, quiet=True).passed      # B_b, not B_b^-1
    assert not check("04.max_composition", lambda o: (o.max(-1).values, o.argmin(-1)), quiet=True).passed
    assert not check("04.softmax_blend", lambda o, s=5.0: (torch.softmax(o, -1) * o).sum(-1),
                     quiet=True).passed                                        # forgot the sharpness
    strict = lambda x, b: ((x > b[:, 0]) & (x < b[:, 1])).all(-1)  # noqa: E731
    assert not check("04.inside_boxes", strict, quiet=True).passed              # faces count as inside


# ---------------------------------------------------------------- the claims (one seeded run)

@pytest.fixture(scope="module")
def experiment():
    # the notebook's configuration (the defaults): the claims are about the numbers it prints;
    # with fewer steps or poses D falls below R (measured), so this is not shrunk further
    return E4.articulated_experiment(progress=False)


def test_claim_deformable_at_least_rigid_in_distribution(experiment):
    t = experiment.iou
    assert t["D"]["test_in"]["iou_uniform"] >= t["R"]["test_in"]["iou_uniform"]
    assert t["D"]["test_in"]["iou_near"] >= t["R"]["test_in"]["iou_near"]


def test_claim_unstructured_drops_most_out_of_distribution(experiment):
    t = experiment.iou
    drop = {k: t[k]["test_in"]["iou_uniform"] - t[k]["test_ood"]["iou_uniform"] for k in t}
    assert drop["U"] == max(drop.values()) and drop["U"] > 0.1


def test_claim_rigid_misses_more_inside_near_joints(experiment):
    """R's cracks: near the limb joints it labels more inside points outside than away from them
    (measured: miss 0.303 vs 0.229 on test_in, 0.291 vs 0.244 on test_ood), while its error rate is
    about the same in both bands (0.195 vs 0.188, 0.200 vs 0.198), as the lecture says; C misses less."""
    for s in ("test_in", "test_ood"):
        row = experiment.bands[s]["R"]
        assert row["miss_joints"] > row["miss_away"] + 0.03, (s, row)
        assert abs(row["error_joints"] - row["error_away"]) < 0.02, (s, row)
        c = experiment.bands[s]["C"]
        assert c["miss_joints"] < c["miss_away"] and c["miss_joints"] < row["miss_joints"], (s, c)


def test_claim_boxes_and_neighbours_help_at_joints(experiment):
    b = experiment.bands["test_ood"]
    assert b["C"]["error_joints"] < b["R"]["error_joints"]
