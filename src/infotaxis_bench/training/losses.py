"""The training losses of the learned surrogates (see `train.py` for the loss per sample):
relative M-norm errors, the velocity error, the gradient-scaling helper and `loss_terms`, the
per-sample parts the trainer, the tests and the benchmarks share."""

from __future__ import annotations

import torch


def rel_m_error(mesh, pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """||pred - true||_M^2 / ||true||_M^2 per sample `(B,)`."""
    return mesh.m_norm2(pred - true) / mesh.m_norm2(true).clamp_min(1e-12)


def velocity_error(mesh, stream: torch.Tensor, v_true: torch.Tensor) -> torch.Tensor:
    """Area-weighted relative error of the learned cell velocity rot grad(psi) against the
    cell averages of the true nodal velocity `v_true (B, n, 2)` -> `(B,)`."""
    v_cell = mesh.cell_velocity(stream)
    v_ref = v_true[:, mesh.tri].mean(2)  # (B, c, 2)
    num = (mesh.area * ((v_cell - v_ref) ** 2).sum(-1)).sum(-1)
    return num / (mesh.area * (v_ref**2).sum(-1)).sum(-1).clamp_min(1e-12)


def effective_rank(
    mesh, W: torch.Tensor, rtol: float = 1e-3, scale_free: bool = False
) -> torch.Tensor:
    """Effective rank `(B,)` of the coarse mass matrices W M W^T of bases `W (B, P, n)`: the
    number of eigenvalues above `rtol` times the largest.

    The plain count also falls when the functions differ in size (an adaptive basis with small
    functions in a plume and large ones elsewhere: a mass ratio of 1,000 reads as rank loss at
    1e-3 although the functions are independent). `scale_free=True` counts the eigenvalues of
    the correlation form D^{-1/2} (W M W^T) D^{-1/2}, D its diagonal, which measures linear
    dependence only."""
    Mc = W @ mesh.mass_apply(W).transpose(1, 2)
    Mc = 0.5 * (Mc + Mc.transpose(1, 2)).double()
    if scale_free:
        d = torch.diagonal(Mc, dim1=1, dim2=2).clamp_min(1e-300).rsqrt()
        Mc = Mc * d[:, :, None] * d[:, None, :]
    ev = torch.linalg.eigvalsh(Mc)
    return (ev > rtol * ev[:, -1:]).sum(-1)


def scale_grad(x: torch.Tensor, c: float) -> torch.Tensor:
    """`x` in value, with its gradient scaled by `c` (0 = detached)."""
    if c == 1.0:
        return x
    if c == 0.0:
        return x.detach()
    return c * x + (1.0 - c) * x.detach()


def loss_terms(
    model,
    ot_loss,
    x,
    d,
    mask,
    f_true,
    u_true,
    teacher: float,
    v_true=None,
    coupling=1.0,
    source_loss: str = "ot",
    field: bool = True,
):
    """Loss parts `(B,)` each: field error, forward (teacher) error, OT, convergence flags and
    the velocity error (CNWF with `v_true (B, n, 2)` given; zeros otherwise). `coupling` scales
    the field error's gradient into the source head (`TrainConfig.source_coupling`). With
    `source_loss="l2"` a sixth part follows: the source's relative M-norm error. `field=False`
    skips the field prediction (its error part is then 0): a source-only training step."""
    mesh = model.mesh
    ctx = model.context(x, d, mask)
    f_hat = model.source(ctx)
    vel = torch.zeros_like(f_hat[:, 0])
    if model.has_forward_model:
        op = model.operator(ctx)
        if v_true is not None and op.stream is not None:
            vel = velocity_error(mesh, op.stream, v_true)
        predict = lambda: model.field_with_operator(op, scale_grad(f_hat, coupling))  # noqa: E731
    else:
        predict = lambda: model.field_from_context(ctx, f_hat)  # noqa: E731
    zero = torch.zeros_like(f_hat[:, 0])
    if field:
        u_hat, conv = predict()
        field_err = rel_m_error(mesh, u_hat, u_true)
    else:
        field_err, conv = zero, torch.ones_like(zero, dtype=torch.bool)
    fwd = zero
    if model.has_forward_model and teacher > 0:
        u_tf, conv_tf = model.field_with_operator(op, f_true)
        fwd = rel_m_error(mesh, u_tf, u_true)
        conv = conv & conv_tf
    w = mesh.weights
    ot = ot_loss(f_hat * w, f_true * w)
    if source_loss == "l2":
        return field_err, fwd, ot, conv, vel, rel_m_error(mesh, f_hat, f_true)
    return field_err, fwd, ot, conv, vel
