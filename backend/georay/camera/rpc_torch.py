"""An RPC camera on torch tensors: differentiable projection, height Jacobian and localisation.

The torch side of :class:`georay.camera.rpc.RPCModel` (which calls these for tensor inputs):
the same conventions ((lon, lat) degrees, h metres above the WGS84 ellipsoid, (col, row) in
GDAL's pixel convention), tensors of any broadcastable shape, evaluated in float64 on the device
of the first tensor argument. ``rpc`` is an RPCModel; importing this module imports torch.
"""

from __future__ import annotations

import torch

from georay.camera.rpc_polynomial import is_torch, monomials, monomials_dH


def float64_tensors(*values):
    """(tensors, device): the values as broadcast float64 tensors on the first tensor's device."""
    ref = next(v for v in values if is_torch(v))
    tensors = (torch.as_tensor(v, dtype=torch.float64, device=ref.device) for v in values)
    return torch.broadcast_tensors(*tensors), ref.device


def coefficients(rpc, device) -> torch.Tensor:
    """[4, 20] float64 coefficient matrix of ``rpc`` on ``device`` (cached with the model)."""
    return rpc.cached(("torchC", device), lambda: torch.as_tensor(rpc.coefficients, dtype=torch.float64, device=device))


def project(rpc, lon, lat, h):
    """(col, row) px of ground points, differentiable (see :meth:`RPCModel.project`)."""
    (lon, lat, h), device = float64_tensors(lon, lat, h)
    L, P, H = rpc.normalised_ground(lon, lat, h)
    M = torch.stack(monomials(L, P, H, torch.ones_like(L)), dim=-1)
    v = M @ coefficients(rpc, device).T
    col, row = rpc.pixel_from_normalised(v[..., 0] / v[..., 1], v[..., 2] / v[..., 3])
    return rpc.bias.apply(col, row)


def height_jacobian(rpc, lon, lat, h):
    """(∂col/∂h, ∂row/∂h) px/m at fixed (lon, lat), differentiable."""
    (lon, lat, h), device = float64_tensors(lon, lat, h)
    L, P, H = rpc.normalised_ground(lon, lat, h)
    one, zero = torch.ones_like(L), torch.zeros_like(L)
    C = coefficients(rpc, device)
    v = torch.stack(monomials(L, P, H, one), -1) @ C.T
    d = torch.stack(monomials_dH(L, P, H, one, zero), -1) @ C.T
    dcol = (d[..., 0] * v[..., 1] - v[..., 0] * d[..., 1]) / v[..., 1] ** 2 * rpc.col_scale / rpc.h_scale
    drow = (d[..., 2] * v[..., 3] - v[..., 2] * d[..., 3]) / v[..., 3] ** 2 * rpc.row_scale / rpc.h_scale
    M = rpc.bias.matrix()
    return M[0, 0] * dcol + M[0, 1] * drow, M[1, 0] * dcol + M[1, 1] * drow


def localize(rpc, col, row, h, tol_px: float, max_iter: int, return_status: bool):
    """Localise in numpy (no gradient), then one Newton step in torch carries the gradient.

    At the converged root the step is zero, so the value is unchanged while its derivative
    is exactly the implicit-function derivative −J⁻¹ ∂F/∂(col, row, h).

    Returns:
        (lon, lat) float64 tensors, degrees, NaN where Newton did not converge [, converged].
    """
    (col, row, h), device = float64_tensors(col, row, h)
    lon0, lat0, ok = rpc.localize(col.detach().cpu().numpy(), row.detach().cpu().numpy(),
                                  h.detach().cpu().numpy(), tol_px=tol_px, max_iter=max_iter,
                                  return_status=True)
    lon0 = torch.as_tensor(lon0, device=device)
    lat0 = torch.as_tensor(lat0, device=device)
    lon_s = torch.where(torch.isfinite(lon0), lon0, torch.zeros_like(lon0) + rpc.lon_off)
    lat_s = torch.where(torch.isfinite(lat0), lat0, torch.zeros_like(lat0) + rpc.lat_off)
    if not (col.requires_grad or row.requires_grad or h.requires_grad):
        out = (lon0, lat0)
    else:
        J = torch.as_tensor(rpc.ground_jacobian(lon_s.cpu().numpy(), lat_s.cpu().numpy(),
                                                h.detach().cpu().numpy()), device=device)
        pc, pr = project(rpc, lon_s, lat_s, h)
        rc, rr = col - pc, row - pr  # zero in value, carries d/d(col,row,h)
        a, b, c, d = J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1]
        det = a * d - b * c
        lon = lon_s + (d * rc - b * rr) / det
        lat = lat_s + (a * rr - c * rc) / det
        nan = torch.full_like(lon, float("nan"))
        okt = torch.as_tensor(ok, device=device)
        out = (torch.where(okt, lon, nan), torch.where(okt, lat, nan))
    if return_status:
        return out + (torch.as_tensor(ok, device=device),)
    return out
