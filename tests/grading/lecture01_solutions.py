"""Student-style solutions of lecture 01, written from the notebook's text alone (no library
reference called), as exercise-cell sources; plus typical wrong answers."""

GRID_IOU = '''# Exercise 01.grid_iou (2 points)
def grid_iou(occ_a, occ_b):
    a = occ_a if occ_a.dtype == torch.bool else occ_a >= 0.5
    b = occ_b if occ_b.dtype == torch.bool else occ_b >= 0.5
    inter = (a & b).flatten(-3).sum(-1).double()
    union = (a | b).flatten(-3).sum(-1).double()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))
'''

OCCUPANCY_FROM_SDF = '''# Exercise 01.occupancy_from_sdf (2 points)
def occupancy_from_sdf(sdf, temperature=0.0):
    if temperature == 0:
        return (sdf < 0).to(sdf.dtype)
    return torch.sigmoid(-sdf / temperature)
'''

PROJECTION_STEP = '''# Exercise 01.projection_step (3 points)
def projection_step(points, distances, gradients):
    n = torch.linalg.norm(gradients, dim=-1, keepdim=True)
    safe = torch.where(n > 0, n, torch.ones_like(n))
    return points - distances.unsqueeze(-1) * torch.where(n > 0, gradients / safe, torch.zeros_like(gradients))
'''

PROJECTION_STEP_UNNORMALISED = '''# Exercise 01.projection_step (3 points)
def projection_step(points, distances, gradients):
    return points - distances.unsqueeze(-1) * gradients
'''

SPHERE_TRACE_STEP = '''# Exercise 01.sphere_trace_step (2 points)
def sphere_trace_step(t, distances, epsilon=1e-3, step_scale=1.0):
    hit = distances < epsilon
    return torch.where(hit, t, t + step_scale * distances), hit
'''

UDF_TO_POINTS = '''# Exercise 01.udf_to_points (4 points)
def udf_to_points(points, distances, bounds, seeds, steps=7, threshold=0.005, train_steps=200, hidden=32):
    net, _ = imp.train_udf(points, distances, bounds, train_steps, batch=512, hidden=hidden,
                           seed=0, progress=False)
    q = seeds.detach()
    for _ in range(steps):
        p = q.detach().requires_grad_(True)
        u = net(p)
        (g,) = torch.autograd.grad(u.sum(), p)
        q = projection_step(p.detach(), u.detach(), g)
    with torch.no_grad():
        u = net(q)
    inside = ((q >= bounds[0]) & (q <= bounds[1])).all(dim=-1)
    return q[(u < threshold) & inside].detach()
'''

UDF_TO_POINTS_NO_BOUNDS = '''# Exercise 01.udf_to_points (4 points)
def udf_to_points(points, distances, bounds, seeds, steps=7, threshold=0.005, train_steps=200, hidden=32):
    net, _ = imp.train_udf(points, distances, bounds, train_steps, batch=512, hidden=hidden,
                           seed=0, progress=False)
    q = seeds
    for _ in range(steps):
        u, g = imp.udf_and_gradient(net, q)
        q = projection_step(q, u, g)
    with torch.no_grad():
        u = net(q)
    return q[u < threshold].detach()
'''

# Plausible wrong answers that passed every visible case before review15 (issue #13); each
# now fails one visible case (tests/grading/test_units.py).
OCCUPANCY_EXP_RATIO = '''# Exercise 01.occupancy_from_sdf (2 points)
def occupancy_from_sdf(sdf, temperature=0.0):
    if temperature == 0:
        return (sdf < 0).to(sdf.dtype)
    e = torch.exp(-sdf / temperature)            # overflows to inf: inf / inf = NaN
    return e / (1 + e)
'''

GRID_IOU_ONE_BATCH_DIM = '''# Exercise 01.grid_iou (2 points)
def grid_iou(occ_a, occ_b):
    a, b = occ_a >= 0.5, occ_b >= 0.5
    a, b = (a.flatten(1), b.flatten(1)) if a.dim() > 3 else (a.flatten(), b.flatten())
    inter, union = (a & b).sum(-1).double(), (a | b).sum(-1).double()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))
'''

PROJECTION_STEP_3D_ONLY = '''# Exercise 01.projection_step (3 points)
def projection_step(points, distances, gradients):
    n = gradients.norm(dim=-1, keepdim=True)
    d = torch.where(n > 0, gradients / torch.where(n > 0, n, torch.ones_like(n)), torch.zeros_like(gradients))
    return points - distances[..., None].expand(*distances.shape, 3) * d
'''

UDF_TO_POINTS_FIXED_NETWORK = UDF_TO_POINTS.replace(
    "train_steps, batch=512, hidden=hidden", "200, batch=512, hidden=32")   # ignores two arguments

UDF_TO_POINTS_3D_AXES = UDF_TO_POINTS.replace(
    "inside = ((q >= bounds[0]) & (q <= bounds[1])).all(dim=-1)",
    "inside = ((q[:, 0] >= bounds[0, 0]) & (q[:, 0] <= bounds[1, 0]) & (q[:, 1] >= bounds[0, 1])\n"
    "              & (q[:, 1] <= bounds[1, 1]) & (q[:, 2] >= bounds[0, 2]) & (q[:, 2] <= bounds[1, 2]))")

SOLVED = {"01.grid_iou": GRID_IOU, "01.occupancy_from_sdf": OCCUPANCY_FROM_SDF,
          "01.projection_step": PROJECTION_STEP, "01.sphere_trace_step": SPHERE_TRACE_STEP,
          "01.udf_to_points": UDF_TO_POINTS}
