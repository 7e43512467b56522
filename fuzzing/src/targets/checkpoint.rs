//! A checkpoint's `policy.json` handed over by anyone: read, checked and built into the
//! network (its weights file absent, so loading ends at the weights).

use learner::model::Model;

/// `policy.json` bytes.
pub fn config(data: &[u8]) {
    let dir = crate::scratch::fresh();
    std::fs::write(dir.join("policy.json"), data).expect("scratch is writable");
    let _ = Model::load(&dir);
}
