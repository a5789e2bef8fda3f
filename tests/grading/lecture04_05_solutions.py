"""Honest solutions of lectures 04 and 05, written from the notebooks' text (not the library's code)."""

FRAMES = '''# Exercise 04.to_bone_frames (3 points)
def to_bone_frames(points, transforms):
    R = transforms[..., :3, :3]
    t = transforms[..., :3, 3]
    d = points[:, :, None, :] - t[:, None]
    return (R.transpose(-1, -2)[:, None] @ d[..., None])[..., 0]
'''

FRAMES_WRONG = '''# Exercise 04.to_bone_frames (3 points)
def to_bone_frames(points, transforms):
    R = transforms[..., :3, :3]
    t = transforms[..., :3, 3]
    return (R[:, None] @ points[:, :, None, :, None])[..., 0] + t[:, None]     # B_b p instead of B_b^-1 p
'''

MAX = '''# Exercise 04.max_composition (2 points)
def max_composition(part_occupancy):
    values, index = torch.max(part_occupancy, dim=-1)
    return values, index
'''

SOFT = '''# Exercise 04.softmax_blend (2 points)
def softmax_blend(part_occupancy, sharpness=5.0):
    w = torch.softmax(sharpness * part_occupancy, dim=-1)
    return (w * part_occupancy).sum(-1)
'''

BOXES = '''# Exercise 04.inside_boxes (2 points)
def inside_boxes(local_points, boxes):
    lo, hi = boxes[:, 0], boxes[:, 1]
    return ((local_points >= lo) & (local_points <= hi)).all(-1)
'''

NASA = '''# Exercise 04.nasa_occupancy (5 points)
def nasa_occupancy(points, transforms, centroids, weights, biases, boxes=None, sharpness=5.0, scale=0.25):
    x = to_bone_frames(points, transforms)
    h = (x - centroids) / scale
    for l in range(len(weights)):
        h = torch.einsum("bnki,kio->bnko", h, weights[l]) + biases[l][:, 0]
        if l < len(weights) - 1:
            h = torch.relu(h)
    o = torch.sigmoid(h[..., 0])
    if boxes is not None:
        o = o * inside_boxes(x, boxes).to(o.dtype)
    if sharpness is None:
        occupancy = max_composition(o)[0]
    else:
        occupancy = softmax_blend(o, sharpness)
    return occupancy, max_composition(o)[1]
'''

BOXES_STRICT_LO = BOXES.replace("local_points >= lo", "local_points > lo")      # the lo faces left out

MAX_INT32 = MAX.replace("return values, index", "return values, index.int()")   # not int64

L04 = {"04.to_bone_frames": FRAMES, "04.max_composition": MAX, "04.softmax_blend": SOFT,
       "04.inside_boxes": BOXES, "04.nasa_occupancy": NASA}

BLEND = '''# Exercise 05.blend_transforms (1 points)
def blend_transforms(weights, transforms):
    return torch.einsum("bnj,bjkl->bnkl", weights, transforms)
'''

BACKWARD = '''# Exercise 05.backward_lbs (3 points)
def backward_lbs(posed_points, weights, transforms):
    T = blend_transforms(weights, transforms)
    A, t = T[..., :3, :3], T[..., :3, 3]
    return torch.linalg.solve(A, (posed_points - t)[..., None])[..., 0]
'''

BROYDEN = '''# Exercise 05.broyden_update (3 points)
def broyden_update(J_inv, dx, dg):
    J_dg = (J_inv @ dg[..., None])[..., 0]
    dxJ = (dx[:, None, :] @ J_inv)[:, 0]
    denom = (dx * J_dg).sum(-1)
    ok = denom.abs() > 1e-12
    safe = torch.where(ok, denom, torch.ones_like(denom))
    update = (dx - J_dg)[:, :, None] * dxJ[:, None, :] / safe[:, None, None]
    return torch.where(ok[:, None, None], J_inv + update, J_inv)
'''

STARTS = '''# Exercise 05.initial_guesses (2 points)
def initial_guesses(posed_points, transforms, bones):
    T = transforms[:, bones]                       # (B, I, 4, 4)
    R, t = T[..., :3, :3], T[..., :3, 3]
    d = posed_points[:, :, None, :] - t[:, None]   # (B, N, I, 3)
    return (R.transpose(-1, -2)[:, None] @ d[..., None])[..., 0]
'''

OCC = '''# Exercise 05.posed_occupancy (2 points)
def posed_occupancy(canonical_occupancy, valid):
    masked = torch.where(valid, canonical_occupancy, torch.zeros_like(canonical_occupancy))
    return masked.max(-1).values
'''

SEARCH = '''# Exercise 05.find_correspondences (5 points)
def find_correspondences(posed_points, transforms, bones, weight_grid, bounds, max_steps=50,
                         converged_below=1e-5, diverged_above=1.0):
    B, N, _ = posed_points.shape
    I = len(bones)
    J = transforms.shape[1]
    x = initial_guesses(posed_points, transforms, bones).reshape(B, N * I, 3)
    target = posed_points[:, :, None, :].expand(B, N, I, 3).reshape(B, N * I, 3)

    def deform(x):
        w = trilinear(weight_grid[None], bounds, x.reshape(-1, 3)).reshape(B, N * I, J)
        T = blend_transforms(w, transforms)
        A = T[..., :3, :3]
        return (A @ x[..., None])[..., 0] + T[..., :3, 3], A

    d, A = deform(x)
    g = d - target
    J_inv = torch.linalg.inv(A)
    norm = g.norm(dim=-1)
    best, best_norm = x.clone(), norm.clone()
    converged = norm < converged_below
    diverged = ~converged & ~(norm <= diverged_above)
    active = ~(converged | diverged)
    for _ in range(max_steps):
        if not active.any():
            break
        dx = -(J_inv @ g[..., None])[..., 0]
        dx = torch.where(active[..., None], dx, torch.zeros_like(dx))
        x_new = x + dx
        g_new = deform(x_new)[0] - target
        J_inv = broyden_update(J_inv.reshape(-1, 3, 3), dx.reshape(-1, 3),
                               (g_new - g).reshape(-1, 3)).reshape(B, N * I, 3, 3)
        x = torch.where(active[..., None], x_new, x)
        g = torch.where(active[..., None], g_new, g)
        norm = g.norm(dim=-1)
        better = active & (norm < best_norm)
        best = torch.where(better[..., None], x, best)
        best_norm = torch.where(better, norm, best_norm)
        ok = active & (norm < converged_below)
        bad = active & ~ok & ~(norm <= diverged_above)
        converged = converged | ok
        diverged = diverged | bad
        active = active & ~(ok | bad)
    return best.reshape(B, N, I, 3), converged.reshape(B, N, I)
'''

L05 = {"05.blend_transforms": BLEND, "05.backward_lbs": BACKWARD, "05.broyden_update": BROYDEN,
       "05.initial_guesses": STARTS, "05.posed_occupancy": OCC, "05.find_correspondences": SEARCH}
