"""Student-style solutions of lecture 02, written from the notebook's text alone (no library
reference called), as exercise-cell sources; plus typical wrong answers."""

VOXELIZE = '''# Exercise 02.voxelize (2 points)
def voxelize(points, bounds, resolution=32):
    single = points.dim() == 2
    if single:
        points, bounds = points[None], bounds[None]
    B = points.shape[0]
    lo, hi = bounds[:, :1], bounds[:, 1:]
    idx = torch.floor((points - lo) / (hi - lo) * resolution).long()
    ok = ((points >= lo) & (points < hi)).all(-1)
    grid = torch.zeros(B, resolution, resolution, resolution, dtype=points.dtype)
    b = torch.arange(B)[:, None].expand(-1, points.shape[1])
    grid[b[ok], idx[..., 0][ok], idx[..., 1][ok], idx[..., 2][ok]] = 1
    return grid[0] if single else grid
'''

SAMPLE_GRID = '''# Exercise 02.sample_grid (3 points)
def sample_grid(grid, points):
    g = 2 * points.flip(-1)[:, :, None, None, :]          # (B, N, 1, 1, 3) as (z, y, x)
    out = torch.nn.functional.grid_sample(grid, g, mode="bilinear", padding_mode="zeros",
                                          align_corners=False)   # (B, C, N, 1, 1)
    return out[..., 0, 0].transpose(1, 2)
'''

MULTISCALE_FEATURES = '''# Exercise 02.multiscale_features (3 points)
def multiscale_features(grids, points, delta):
    offsets = [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    d = delta * torch.tensor(offsets, dtype=points.dtype)
    out = []
    for grid in grids:
        for k in range(7):
            out.append(sample_grid(grid, points + d[k]))
    return torch.cat(out, -1)
'''

FIT_POINT_DECODER = '''# Exercise 02.fit_point_decoder (4 points)
def fit_point_decoder(points, bounds, queries, occupancy, resolution=16, scales=3, steps=30, lr=1e-2, hidden=32):
    X = voxelize(points, bounds, resolution)
    grids = ifnet.pooled_pyramid(X, scales)
    x = ifnet.to_unit_cube(queries, bounds)
    phi = multiscale_features(grids, x, 1 / resolution)
    f = ifnet.point_decoder(7 * scales, hidden, seed=0)
    opt = torch.optim.Adam(f.parameters(), lr=lr)
    losses = []
    for _ in range(steps):
        loss = torch.nn.functional.binary_cross_entropy_with_logits(f(phi)[..., 0], occupancy)
        losses.append(loss.item())
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        prob = torch.sigmoid(f(phi)[..., 0])
    return torch.tensor(losses), prob
'''

FIT_POINT_DECODER_LOSS_AFTER_STEP = '''# Exercise 02.fit_point_decoder (4 points)
def fit_point_decoder(points, bounds, queries, occupancy, resolution=16, scales=3, steps=30, lr=1e-2, hidden=32):
    X = voxelize(points, bounds, resolution)
    phi = multiscale_features(ifnet.pooled_pyramid(X, scales), ifnet.to_unit_cube(queries, bounds),
                              1 / resolution)
    f = ifnet.point_decoder(7 * scales, hidden, seed=0)
    opt = torch.optim.Adam(f.parameters(), lr=lr)
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    losses = []
    for _ in range(steps):
        loss = bce(f(phi)[..., 0], occupancy)
        opt.zero_grad()
        loss.backward()
        opt.step()
        with torch.no_grad():
            losses.append(bce(f(phi)[..., 0], occupancy).item())
    with torch.no_grad():
        prob = torch.sigmoid(f(phi)[..., 0])
    return torch.tensor(losses), prob
'''

MULTISCALE_OFFSET_MAJOR = '''# Exercise 02.multiscale_features (3 points)
def multiscale_features(grids, points, delta):
    offsets = [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    d = delta * torch.tensor(offsets, dtype=points.dtype)
    return torch.cat([sample_grid(grid, points + d[k]) for k in range(7) for grid in grids], -1)
'''

VOXELIZE_DEFAULT_16 = VOXELIZE.replace("resolution=32", "resolution=16")   # the capstone's R as default

SOLVED = {"02.voxelize": VOXELIZE, "02.sample_grid": SAMPLE_GRID,
          "02.multiscale_features": MULTISCALE_FEATURES, "02.fit_point_decoder": FIT_POINT_DECODER}
