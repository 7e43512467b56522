//! The learner (issue "Learning"): so far the advantage annotation of eq. td_advantage,
//! which any value model feeds. The built-in policy, the value model and training are
//! still to come.

pub mod advantage;
