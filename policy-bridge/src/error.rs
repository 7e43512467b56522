//! Errors of the bridge.

/// What went wrong between the loop and a policy.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// A frame that is not what the protocol says (names what is wrong).
    #[error("malformed message: {0}")]
    Malformed(String),
    /// The peer speaks another version of our protocol.
    #[error("protocol version mismatch: we speak {ours}, the peer {theirs}")]
    Version {
        /// Ours.
        ours: u32,
        /// Theirs.
        theirs: u32,
    },
    /// The policy server reported an error (openpi sends a text frame with the traceback).
    #[error("policy server error: {0}")]
    Server(String),
    /// The policy's reply has the wrong shape.
    #[error("policy reply: {0}")]
    BadReply(String),
    /// Connecting, sending or receiving failed.
    #[error("{context}: {cause}")]
    Transport {
        /// What we were doing.
        context: String,
        /// Why it failed.
        cause: String,
    },
    /// The connection is closed.
    #[error("the policy connection is closed")]
    Closed,
}

impl BridgeError {
    /// A transport error: what we were doing, and why it failed.
    pub fn transport(context: impl Into<String>, cause: impl std::fmt::Display) -> Self {
        BridgeError::Transport { context: context.into(), cause: cause.to_string() }
    }
}
