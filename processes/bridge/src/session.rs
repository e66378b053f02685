//! The zenoh configuration of a bridge or a station tool: mode, endpoints and scouting, on top
//! of zenoh's defaults or of a configuration file.

use std::path::Path;

use crate::Mode;

/// Checks a zenoh endpoint of this build: `tcp/HOST:PORT` (the only transport compiled in).
pub fn check_endpoint(endpoint: &str) -> Result<(), String> {
    let accepted = "use tcp/IP:port, e.g. \"tcp/127.0.0.1:7447\" (TCP is the only transport \
                    this build has)";
    let Some(addr) = endpoint.strip_prefix("tcp/") else {
        return Err(format!("\"{endpoint}\" is not a TCP endpoint; {accepted}"));
    };
    let addr = addr.split('#').next().unwrap_or(addr);
    let port = addr
        .rsplit_once(':')
        .map(|(host, port)| (host, port.parse::<u16>()));
    match port {
        Some((host, Ok(_))) if !host.is_empty() => {}
        _ => return Err(format!("\"{endpoint}\" has no host and port; {accepted}")),
    }
    endpoint
        .parse::<zenoh::config::EndPoint>()
        .map(|_| ())
        .map_err(|e| format!("\"{endpoint}\": {e}; {accepted}"))
}

/// How a session joins the network.
#[derive(Debug, Clone, Copy)]
pub struct Options<'a> {
    /// Peer or client.
    pub mode: Mode,
    /// Endpoints to connect to.
    pub connect: &'a [String],
    /// Endpoints to listen on (a peer's only: zenoh's default, a random port on every
    /// interface, is replaced by this list, often empty).
    pub listen: &'a [String],
    /// Multicast scouting.
    pub scouting: bool,
    /// A configuration file to start from.
    pub file: Option<&'a Path>,
}

/// The zenoh configuration for `opts`.
pub fn config(opts: &Options<'_>) -> Result<zenoh::Config, String> {
    let mut config = match opts.file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| format!("zenoh configuration {}: {e}", path.display()))?,
        None => zenoh::Config::default(),
    };
    for e in opts.connect.iter().chain(opts.listen) {
        check_endpoint(e)?;
    }
    let list = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    let set = |config: &mut zenoh::Config, key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| format!("zenoh configuration {key} = {value}: {e}"))
    };
    set(&mut config, "mode", format!("\"{}\"", opts.mode.name()))?;
    if !opts.connect.is_empty() || opts.file.is_none() {
        set(&mut config, "connect/endpoints", list(opts.connect))?;
    }
    if !opts.listen.is_empty() || opts.file.is_none() {
        set(&mut config, "listen/endpoints", list(opts.listen))?;
    }
    if opts.file.is_none() || opts.scouting {
        set(
            &mut config,
            "scouting/multicast/enabled",
            opts.scouting.to_string(),
        )?;
    }
    Ok(config)
}

/// The configuration of a station tool: a client of the router (or listening peer) at
/// `endpoint`, which must answer when the tool starts.
pub fn station(endpoint: &str) -> Result<zenoh::Config, String> {
    config(&Options {
        mode: Mode::Client,
        connect: &[endpoint.to_string()],
        listen: &[],
        scouting: false,
        file: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_tcp_endpoints_with_a_port_are_accepted() {
        assert_eq!(check_endpoint("tcp/127.0.0.1:7447"), Ok(()));
        assert_eq!(check_endpoint("tcp/[::1]:7447"), Ok(()));
        assert_eq!(check_endpoint("tcp/station.local:7447"), Ok(()));
        for bad in [
            "127.0.0.1:7447",
            "udp/127.0.0.1:7447",
            "tcp/127.0.0.1",
            "tcp/:7447",
        ] {
            let e = check_endpoint(bad).unwrap_err();
            assert!(e.contains("tcp/IP:port"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_peer_listens_only_where_it_is_told() {
        let c = config(&Options {
            mode: Mode::Peer,
            connect: &["tcp/127.0.0.1:7447".into()],
            listen: &[],
            scouting: false,
            file: None,
        })
        .unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
        assert!(
            c.get_json("connect/endpoints")
                .unwrap()
                .contains("127.0.0.1:7447")
        );
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
    }

    #[test]
    fn a_configuration_file_is_the_base_and_a_bad_one_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("zenoh.json5");
        std::fs::write(&path, "{ scouting: { multicast: { enabled: true } } }").unwrap();
        let c = config(&Options {
            mode: Mode::Peer,
            connect: &["tcp/127.0.0.1:7447".into()],
            listen: &[],
            scouting: false,
            file: Some(&path),
        })
        .unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "true");
        std::fs::write(&path, "{ mode: ").unwrap();
        let e = config(&Options {
            mode: Mode::Peer,
            connect: &[],
            listen: &[],
            scouting: false,
            file: Some(&path),
        })
        .unwrap_err();
        assert!(e.contains("zenoh.json5"), "{e}");
    }
}
