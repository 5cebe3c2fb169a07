//! `trainer inspect`: a weights file's header as aligned text or JSON.

use std::fmt::Write;

use actionmap_core::spec::HeadKind;
use actionmap_trainer::model::Model;

/// The header, one field per line.
pub fn text(model: &Model) -> String {
    let s = &model.spec;
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(
        out,
        "kind      {:?}\nlayout    {}\ntrans     {:?}\nrot       {:?}",
        s.kind,
        s.layout,
        s.trans_grid.shape(),
        s.rot_grid.map(|g| g.shape())
    );
    let _ = writeln!(
        out,
        "sigma     {} / {}\npad       {}\nchunk     {}\ndecoder   {}",
        s.sigma_trans, s.sigma_rot, s.pad, s.chunk, s.decoder
    );
    let _ = writeln!(
        out,
        "input     {:?} H = {}{}\nwidths    hidden {} x {} blocks, trans {}, rot {}",
        s.input,
        s.in_dim,
        if s.input_norm {
            ", standardized by the head"
        } else {
            ""
        },
        s.hidden,
        s.blocks,
        s.trans_hidden,
        s.rot_hidden
    );
    let _ = writeln!(
        out,
        "gripper   open {} close {}\nparams    {}",
        s.gripper.open,
        s.gripper.close,
        model.params.len()
    );
    for (i, n) in s.norm.iter().enumerate() {
        let _ = writeln!(out, "dim {i}     q01 {:>10.5}  q99 {:>10.5}", n.q01, n.q99);
    }
    out
}

/// The header as a JSON object.
pub fn json(model: &Model) -> serde_json::Value {
    let s = &model.spec;
    serde_json::json!({
        "kind": match s.kind { HeadKind::Heatmap => "heatmap", HeadKind::Regression => "l1" },
        "layout": s.layout.to_string(),
        "trans_grid": s.trans_grid.shape(),
        "rot_grid": s.rot_grid.map(|g| g.shape()),
        "sigma": s.sigma_trans,
        "sigma_rot": s.sigma_rot,
        "pad": s.pad,
        "q01": s.norm.iter().map(|n| n.q01).collect::<Vec<_>>(),
        "q99": s.norm.iter().map(|n| n.q99).collect::<Vec<_>>(),
        "chunk": s.chunk,
        "decoder": s.decoder.to_string(),
        "input": format!("{:?}", s.input),
        "in_dim": s.in_dim,
        "input_norm": s.input_norm,
        "hidden": s.hidden,
        "blocks": s.blocks,
        "trans_hidden": s.trans_hidden,
        "rot_hidden": s.rot_hidden,
        "gripper": { "open": s.gripper.open, "close": s.gripper.close },
        "params": model.params.len(),
    })
}
