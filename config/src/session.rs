//! Opening the Zenoh session a [`FleetConfig`] describes.
//!
//! The embedded default is a peer on loopback with multicast and gossip scouting off: nothing
//! leaves the machine and peers find each other only through the endpoints named in the config.

use crate::{FleetConfig, TlsConfig, ZenohMode};

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("zenoh config key {key}: {reason}")]
    Config { key: String, reason: String },
    #[error("cannot open zenoh session ({mode} mode, listen {listen:?}, connect {connect:?}): {reason}")]
    Open { mode: &'static str, listen: Vec<String>, connect: Vec<String>, reason: String },
}

/// The `zenoh::Config` for a fleet config.
pub fn zenoh_config(fleet: &FleetConfig) -> Result<zenoh::Config, SessionError> {
    let z = &fleet.zenoh;
    let mut config = zenoh::Config::default();
    let mut set = |key: &str, value: serde_json::Value| {
        config
            .insert_json5(key, &value.to_string())
            .map_err(|e| SessionError::Config { key: key.into(), reason: e.to_string() })
    };
    set("mode", serde_json::json!(mode_name(z.mode)))?;
    // Client sessions do not listen; peers and routers listen where the config says.
    if z.mode != ZenohMode::Client {
        set("listen/endpoints", serde_json::json!(z.listen))?;
    }
    set("connect/endpoints", serde_json::json!(z.connect))?;
    set("scouting/multicast/enabled", serde_json::json!(z.multicast_scouting))?;
    set("scouting/gossip/enabled", serde_json::json!(false))?;
    if let Some(TlsConfig { root_ca_certificate, certificate, private_key, mutual }) = &z.tls {
        let path = |p: &std::path::Path| serde_json::json!(p.display().to_string());
        set("transport/link/tls/root_ca_certificate", path(root_ca_certificate))?;
        set("transport/link/tls/listen_certificate", path(certificate))?;
        set("transport/link/tls/listen_private_key", path(private_key))?;
        set("transport/link/tls/connect_certificate", path(certificate))?;
        set("transport/link/tls/connect_private_key", path(private_key))?;
        set("transport/link/tls/enable_mtls", serde_json::json!(mutual))?;
    }
    if let Some(path) = &z.access_control {
        let key = "access_control";
        let text = std::fs::read_to_string(path)
            .map_err(|e| SessionError::Config { key: key.into(), reason: format!("{}: {e}", path.display()) })?;
        config
            .insert_json5(key, &text)
            .map_err(|e| SessionError::Config { key: key.into(), reason: format!("{}: {e}", path.display()) })?;
    }
    Ok(config)
}

fn mode_name(mode: ZenohMode) -> &'static str {
    match mode {
        ZenohMode::Peer => "peer",
        ZenohMode::Client => "client",
        ZenohMode::Router => "router",
    }
}

/// Opens the fleet's Zenoh session.
pub async fn open_session(fleet: &FleetConfig) -> Result<zenoh::Session, SessionError> {
    let config = zenoh_config(fleet)?;
    zenoh::open(config).await.map_err(|e| SessionError::Open {
        mode: mode_name(fleet.zenoh.mode),
        listen: fleet.zenoh.listen.clone(),
        connect: fleet.zenoh.connect.clone(),
        reason: e.to_string(),
    })
}

/// A `tcp/127.0.0.1:PORT` endpoint on a port that was free a moment ago, for a peer that others
/// must find (zenoh's stable API does not report the port it chose for `:0`). Another process
/// could take the port in between; callers that cannot tolerate that name a fixed port.
/// [`open_session`] for plain threads (zenoh's `Wait` API), as the nodes use it.
pub fn open_session_blocking(fleet: &FleetConfig) -> Result<zenoh::Session, SessionError> {
    use zenoh::Wait;
    let config = zenoh_config(fleet)?;
    zenoh::open(config).wait().map_err(|e| SessionError::Open {
        mode: mode_name(fleet.zenoh.mode),
        listen: fleet.zenoh.listen.clone(),
        connect: fleet.zenoh.connect.clone(),
        reason: e.to_string(),
    })
}

pub fn free_loopback_endpoint() -> std::io::Result<String> {
    let listener = std::net::TcpListener::bind(("127.0.0.1", 0))?;
    Ok(format!("tcp/127.0.0.1:{}", listener.local_addr()?.port()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn loopback_peer(listen: Vec<String>, connect: Vec<String>) -> FleetConfig {
        let mut fleet = FleetConfig::default();
        fleet.zenoh.listen = listen;
        fleet.zenoh.connect = connect;
        fleet
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn two_loopback_peers_put_and_get() {
        let endpoint = free_loopback_endpoint().unwrap();
        let cloud = open_session(&loopback_peer(vec![endpoint.clone()], vec![])).await.unwrap();
        let robot = open_session(&loopback_peer(vec!["tcp/127.0.0.1:0".into()], vec![endpoint])).await.unwrap();

        // put -> subscriber
        let subscriber = cloud.declare_subscriber("planloc/test/robot/r1/status").await.unwrap();
        let received = tokio::time::timeout(Duration::from_secs(10), async {
            loop {
                robot.put("planloc/test/robot/r1/status", b"hello".to_vec()).await.unwrap();
                if let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_millis(200), subscriber.recv_async()).await
                {
                    return sample.payload().to_bytes().to_vec();
                }
            }
        })
        .await
        .expect("no sample arrived within 10 s");
        assert_eq!(received, b"hello");

        // get -> queryable
        let queryable = cloud.declare_queryable("planloc/test/model/manifest").await.unwrap();
        let server = tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                query.reply(query.key_expr().clone(), b"manifest-v1".to_vec()).await.unwrap();
            }
        });
        let reply = tokio::time::timeout(Duration::from_secs(10), async {
            loop {
                let replies = robot.get("planloc/test/model/manifest").await.unwrap();
                if let Ok(reply) = replies.recv_async().await
                    && let Ok(sample) = reply.result()
                {
                    return sample.payload().to_bytes().to_vec();
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
        .await
        .expect("no reply within 10 s");
        assert_eq!(reply, b"manifest-v1");
        server.abort();
    }

    #[test]
    fn the_default_is_a_loopback_peer_without_scouting() {
        let config = zenoh_config(&FleetConfig::default()).unwrap();
        let json = format!("{config}");
        assert!(json.contains("127.0.0.1"), "{json}");
        assert_eq!(config.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(config.get_json("scouting/gossip/enabled").unwrap(), "false");
        assert_eq!(config.get_json("mode").unwrap(), "\"peer\"");
    }
}
