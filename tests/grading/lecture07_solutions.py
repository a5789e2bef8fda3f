"""Student-style solutions of lecture 07 (no library reference called), as cell sources.

Written from the notebook's text alone (markdown, stub docstrings, the calls after each exercise and
help() of the public functions it imports), without reading vatutor/exercises/lecture07.py or the
reference implementations, as a student would. Each passed check() and the grader in full at the
first try.
"""

SHAPE_WARP = '''# Exercise 07.shape_warp (3 points)
def shape_warp(points, shaped_vertices, offsets, k=4):
    out = []
    for chunk in points.split(4096):
        d = torch.cdist(chunk, shaped_vertices)                  # (n, V)
        d_k, idx = d.topk(k, dim=1, largest=False)               # (n, k)
        inv = 1.0 / d_k.clamp(min=1e-8)
        a = inv / inv.sum(1, keepdim=True)
        out.append(chunk - (a[..., None] * offsets[idx]).sum(1))
    return torch.cat(out)
'''

GAUSSIAN_CODES = '''# Exercise 07.gaussian_codes (2 points)
def gaussian_codes(codes, eps, ridge=1e-4):
    S, D = codes.shape
    mu = codes.mean(0)
    c = codes - mu
    sigma = c.T @ c / (S - 1) + ridge * torch.eye(D, dtype=codes.dtype)
    L = torch.linalg.cholesky(sigma)
    return mu + eps @ L.T
'''

GAN_LOSSES = '''# Exercise 07.gan_losses (2 points)
def gan_losses(real_logits, fake_logits):
    sp = torch.nn.functional.softplus
    loss_d = sp(-real_logits).mean() + sp(fake_logits).mean()
    loss_g = sp(-fake_logits).mean()
    return loss_d, loss_g
'''

MARKER_DISTANCES = '''# Exercise 07.marker_distances (1 point)
def marker_distances(points, markers):
    return (points[:, None, :] - markers[None, :, :]).norm(dim=-1)
'''

# the capstone, from the notebook's three steps; it calls the two functions above
GENERATE_OCCUPANCY = '''# Exercise 07.generate_occupancy (5 points)
def generate_occupancy(train_codes, eps, points, shaped_vertices, offsets, W0, b0, W1, b1, W2, b2, k=4):
    sp = torch.nn.functional.softplus
    z = gaussian_codes(train_codes, eps)                         # (M, D)
    x = shape_warp(points, shaped_vertices, offsets, k)          # (N, 3)
    g = positional_encoding(x, 5)                                # (N, 33)
    M, N = z.shape[0], g.shape[0]
    h = torch.cat([g[None].expand(M, N, g.shape[1]), z[:, None].expand(M, N, z.shape[1])], dim=-1)
    h = sp(h @ W0.T + b0)
    h = sp(h @ W1.T + b1)
    out = h @ W2.T + b2
    return torch.sigmoid(out[..., 0])
'''

SOLVED = {"07.shape_warp": SHAPE_WARP, "07.gaussian_codes": GAUSSIAN_CODES, "07.gan_losses": GAN_LOSSES,
          "07.marker_distances": MARKER_DISTANCES, "07.generate_occupancy": GENERATE_OCCUPANCY}
FUNCTIONS = {"07.shape_warp": "shape_warp", "07.gaussian_codes": "gaussian_codes", "07.gan_losses": "gan_losses",
             "07.marker_distances": "marker_distances", "07.generate_occupancy": "generate_occupancy"}

# two typical mistakes: the warp added instead of subtracted (the capstone warps with it), and the
# Cholesky factor applied untransposed, z = mu + eps L instead of mu + eps L^T (the capstone samples with it)
SHAPE_WARP_REVERSED = SHAPE_WARP.replace("out.append(chunk - (a[..., None]", "out.append(chunk + (a[..., None]")
GAUSSIAN_CODES_UNTRANSPOSED = GAUSSIAN_CODES.replace("return mu + eps @ L.T", "return mu + eps @ L")
