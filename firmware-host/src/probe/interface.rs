//! What the OS says of a SocketCAN interface: up or down, bit rate, automatic restart
//! after bus-off (`restart-ms`), controller state and error counters, read with
//! iproute2's `ip -details -statistics -json link show dev NAME` (Linux keeps the CAN
//! settings in netlink, not in sysfs).

use serde::Deserialize;

/// The bit rate the Piper arms talk at, bit/s.
pub const PIPER_BITRATE: u64 = 1_000_000;

/// The interface's state, as far as the OS reported it.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct InterfaceState {
    /// `UP` among the interface's flags.
    pub up: bool,
    /// `can`, `vcan`, ... (`info_kind`).
    pub kind: Option<String>,
    /// Nominal bit rate, bit/s.
    pub bitrate: Option<u64>,
    /// Automatic restart after bus-off, ms (0: off).
    pub restart_ms: Option<u64>,
    /// Controller state (`ERROR-ACTIVE`, `ERROR-WARNING`, `ERROR-PASSIVE`, `BUS-OFF`, `STOPPED`).
    pub state: Option<String>,
    /// Transmit and receive error counters.
    pub berr_counter: Option<(u64, u64)>,
    /// Bus-off events since the interface came up.
    pub bus_off: Option<u64>,
    /// Restarts since the interface came up.
    pub restarts: Option<u64>,
}

#[derive(Deserialize)]
struct Link {
    #[serde(default)]
    flags: Vec<String>,
    linkinfo: Option<LinkInfo>,
}

#[derive(Deserialize)]
struct LinkInfo {
    info_kind: Option<String>,
    info_data: Option<InfoData>,
    info_xstats: Option<XStats>,
}

#[derive(Deserialize)]
struct InfoData {
    state: Option<String>,
    restart_ms: Option<u64>,
    bittiming: Option<BitTiming>,
    berr_counter: Option<BerrCounter>,
}

#[derive(Deserialize)]
struct BitTiming {
    bitrate: Option<u64>,
}

#[derive(Deserialize)]
struct BerrCounter {
    tx: u64,
    rx: u64,
}

#[derive(Deserialize)]
struct XStats {
    bus_off: Option<u64>,
    restarts: Option<u64>,
}

/// Largest `ip` output read, bytes (one interface's JSON is about 2 KB).
const MAX_OUTPUT: usize = 1 << 20;

/// Parses `ip -details -statistics -json link show dev NAME`.
pub fn parse(json: &str) -> Result<InterfaceState, String> {
    if json.len() > MAX_OUTPUT {
        return Err(format!("ip printed {} bytes, more than the {MAX_OUTPUT} expected", json.len()));
    }
    let links: Vec<Link> = serde_json::from_str(json).map_err(|e| format!("ip's JSON: {e}"))?;
    let link = links.into_iter().next().ok_or("ip listed no interface")?;
    let info = link.linkinfo;
    let data = info.as_ref().and_then(|i| i.info_data.as_ref());
    let xstats = info.as_ref().and_then(|i| i.info_xstats.as_ref());
    Ok(InterfaceState {
        up: link.flags.iter().any(|f| f == "UP"),
        kind: info.as_ref().and_then(|i| i.info_kind.clone()),
        bitrate: data.and_then(|d| d.bittiming.as_ref()).and_then(|b| b.bitrate),
        restart_ms: data.and_then(|d| d.restart_ms),
        state: data.and_then(|d| d.state.clone()),
        berr_counter: data.and_then(|d| d.berr_counter.as_ref()).map(|b| (b.tx, b.rx)),
        bus_off: xstats.and_then(|x| x.bus_off),
        restarts: xstats.and_then(|x| x.restarts),
    })
}

/// Reads interface `name` with `ip`.
pub fn read(name: &str) -> Result<InterfaceState, String> {
    let out = std::process::Command::new("ip")
        .args(["-details", "-statistics", "-json", "link", "show", "dev", name])
        .output()
        .map_err(|e| format!("running `ip` (iproute2): {e}"))?;
    if !out.status.success() {
        return Err(format!("`ip link show dev {name}`: {}", String::from_utf8_lossy(&out.stderr).trim()));
    }
    parse(&String::from_utf8_lossy(&out.stdout))
}

/// What is wrong with `s` for a Piper bus (empty: nothing), each with its remedy.
pub fn problems(name: &str, s: &InterfaceState) -> Vec<String> {
    let mut out = Vec::new();
    let setup = format!("`sudo ip link set {name} up type can bitrate {PIPER_BITRATE} restart-ms 100`");
    if s.kind.as_deref() != Some("can") {
        out.push(format!("is a {} interface, not a CAN controller", s.kind.as_deref().unwrap_or("non-CAN")));
        return out;
    }
    if !s.up {
        out.push(format!("is down (bring it up: {setup})"));
    }
    match s.bitrate {
        Some(PIPER_BITRATE) => {}
        Some(b) => out.push(format!("runs at {b} bit/s, the arms at {PIPER_BITRATE} ({setup})")),
        None => out.push(format!("has no bit rate set ({setup})")),
    }
    if s.restart_ms.unwrap_or(0) == 0 {
        out.push(format!("has no restart-ms: after a bus-off it stays off until set up again ({setup})"));
    }
    if let Some(state) = &s.state
        && state != "ERROR-ACTIVE"
    {
        out.push(format!("controller is {state}"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// iproute2 6.x's output for a USB CAN adapter at 1 Mbit/s (trimmed of fields not read).
    const GOOD: &str = r#"[{"ifindex":5,"ifname":"can0","flags":["NOARP","UP","LOWER_UP","ECHO"],"mtu":16,
        "operstate":"UP","linkinfo":{"info_kind":"can","info_data":{"ctrlmode":[],"state":"ERROR-ACTIVE",
        "berr_counter":{"tx":0,"rx":3},"restart_ms":100,"bittiming":{"bitrate":1000000,"sample_point":"0.750",
        "tq":125,"prop_seg":2,"phase_seg1":3,"phase_seg2":2,"sjw":1,"brp":1}},
        "info_xstats":{"restarts":1,"bus_error":0,"arbitration_lost":0,"error_warning":0,"error_passive":0,
        "bus_off":1}},"stats64":{"rx":{"bytes":800,"packets":100},"tx":{"bytes":8,"packets":1}}}]"#;

    #[test]
    fn a_ready_interface_reads_whole_and_has_no_problems() {
        let s = parse(GOOD).unwrap();
        assert!(s.up && s.kind.as_deref() == Some("can"));
        assert_eq!((s.bitrate, s.restart_ms, s.berr_counter), (Some(1_000_000), Some(100), Some((0, 3))));
        assert_eq!((s.bus_off, s.restarts), (Some(1), Some(1)));
        assert!(problems("can0", &s).is_empty(), "{:?}", problems("can0", &s));
    }

    #[test]
    fn each_wrong_setting_is_named_with_its_remedy() {
        let slow = GOOD.replace("1000000", "500000").replace("\"restart_ms\":100", "\"restart_ms\":0");
        let p = problems("can0", &parse(&slow).unwrap());
        assert!(p[0].contains("500000 bit/s") && p[0].contains("bitrate 1000000"), "{p:?}");
        assert!(p[1].contains("restart-ms"), "{p:?}");
        let down = GOOD.replace("\"NOARP\",\"UP\",", "\"NOARP\",").replace("ERROR-ACTIVE", "BUS-OFF");
        let p = problems("can0", &parse(&down).unwrap());
        assert!(p[0].contains("is down") && p[1].contains("BUS-OFF"), "{p:?}");
        let vcan = r#"[{"ifname":"vcan0","flags":["NOARP","UP","LOWER_UP"],"linkinfo":{"info_kind":"vcan"}}]"#;
        assert!(problems("vcan0", &parse(vcan).unwrap())[0].contains("vcan interface"));
        assert!(parse("[]").unwrap_err().contains("no interface"));
        assert!(parse("not json").unwrap_err().contains("JSON"));
    }
}
