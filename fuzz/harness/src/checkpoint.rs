//! `checkpoint`: arbitrary bytes as a training checkpoint through the loader `fit --resume`
//! uses. Loading must never panic; what loads is consistent (moments as long as the
//! parameters, as many as the spec has, the sampler's cursor inside its epoch), and writing it
//! again gives a file that loads to the same state.

use std::path::Path;

use actionmap_trainer::checkpoint::{decode, encode, State};

fn same(a: &State, b: &State) -> bool {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    bits(&a.model.params) == bits(&b.model.params)
        && bits(&a.opt.m) == bits(&b.opt.m)
        && bits(&a.opt.v) == bits(&b.opt.v)
        && a.opt.t == b.opt.t
        && a.opt.weight_decay.to_bits() == b.opt.weight_decay.to_bits()
        && a.model.spec == b.model.spec
        && (a.step, a.rng, a.cursor) == (b.step, b.rng, b.cursor)
        && a.order == b.order
        && a.curve.len() == b.curve.len()
        && a.stop.history.len() == b.stop.history.len()
        && (a.stop.best, a.stop.stopped) == (b.stop.best, b.stop.stopped)
        && bits(&a.stop.best_params) == bits(&b.stop.best_params)
}

/// See the module documentation.
pub fn checkpoint(data: &[u8]) {
    let path = Path::new("fuzz-input.ckpt");
    let Ok(state) = decode(data, path) else {
        return;
    };
    let n = state.model.params.len();
    assert_eq!(
        state.model.spec.param_count().ok(),
        Some(n),
        "parameter count"
    );
    assert_eq!(
        (state.opt.m.len(), state.opt.v.len()),
        (n, n),
        "moment lengths"
    );
    assert!(state.cursor <= state.order.len(), "cursor past the epoch");
    let bytes =
        encode(&state).unwrap_or_else(|e| panic!("a loaded checkpoint does not encode: {e}"));
    let again =
        decode(&bytes, path).unwrap_or_else(|e| panic!("a written checkpoint does not load: {e}"));
    assert!(
        same(&state, &again),
        "a checkpoint changed on a write and a load"
    );
}
