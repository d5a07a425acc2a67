//! The routers the repo ships, started on loopback as a lab runs them, and a session per
//! role through each: `router-acl.json5` with a login per role, and `router-tls.json5`
//! with a certificate per role from `deploy/security/make-certs.sh`.

use std::path::{Path, PathBuf};

use serde_json::json;
use shapeservo_protocol::CellId;
use shapeservo_protocol::session::{Mode, ZenohArgs};

use crate::{endpoint, open_listening, within};

/// Every role the shipped access control knows, as user name and certificate name.
pub const ROLES: [&str; 6] = ["camera", "robot", "planner", "predictor", "operator", "viewer"];

/// How sessions prove who they are to the router.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Authentication {
    /// `router-acl.json5`: user name and password.
    Logins,
    /// `router-tls.json5`: mutual TLS, subjects by certificate common name.
    Certificates,
}

/// One of the shipped routers, on a loopback port, with what its sessions need to log in.
#[derive(Debug)]
pub struct ShippedRouter {
    pub authentication: Authentication,
    pub cell: CellId,
    pub port: u16,
    dir: PathBuf,
    router: zenoh::Session,
}

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The lab's test CA and a certificate per role in `dir`, by the shipped script.
pub fn make_certs(dir: &Path) {
    let status = std::process::Command::new(repo().join("deploy/security/make-certs.sh"))
        .arg(dir)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap_or_else(|e| panic!("make-certs.sh does not run (it needs openssl): {e}"));
    assert!(status.success(), "make-certs.sh failed");
}

pub fn set(config: &mut zenoh::Config, key: &str, value: serde_json::Value) {
    config.insert_json5(key, &value.to_string()).unwrap_or_else(|e| panic!("{key} = {value}: {e}"));
}

fn password(role: &str) -> String {
    format!("pw-{role}")
}

/// The shipped TLS client config towards `port`, trusting `ca_dir`'s CA, presenting the
/// certificate of `role` from `cert_dir`, or none.
pub fn tls_client(port: u16, ca_dir: &Path, identity: Option<(&Path, &str)>) -> zenoh::Config {
    let mut config = zenoh::Config::from_file(repo().join("deploy/zenoh/client-tls.json5")).unwrap_or_else(|e| panic!("{e}"));
    set(&mut config, "connect/endpoints", json!([format!("tls/127.0.0.1:{port}")]));
    // Give up after a few seconds instead of retrying forever, so that a refusal shows.
    set(&mut config, "connect/timeout_ms", json!(3000));
    set(&mut config, "connect/exit_on_failure", json!(true));
    set(&mut config, "transport/link/tls/root_ca_certificate", json!(ca_dir.join("ca.pem")));
    let (certificate, key) = match identity {
        Some((dir, role)) => (json!(dir.join(format!("{role}.pem"))), json!(dir.join(format!("{role}.key")))),
        None => (serde_json::Value::Null, serde_json::Value::Null),
    };
    set(&mut config, "transport/link/tls/connect_certificate", certificate);
    set(&mut config, "transport/link/tls/connect_private_key", key);
    config
}

impl ShippedRouter {
    /// Starts the shipped router for `authentication` on a loopback port; `name` keeps
    /// the cell and the temporary files of parallel tests apart.
    pub async fn start(authentication: Authentication, name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("shapeservo-router-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let certs = dir.join("tls");
        if authentication == Authentication::Certificates {
            make_certs(&certs);
        }
        let dictionary = dir.join("users.txt");
        if authentication == Authentication::Logins {
            let lines: String = ROLES.iter().map(|role| format!("{role}:{}\n", password(role))).collect();
            std::fs::write(&dictionary, lines).unwrap_or_else(|e| panic!("{e}"));
        }
        let config_for = |port: u16| match authentication {
            Authentication::Logins => {
                let mut config =
                    zenoh::Config::from_file(repo().join("deploy/zenoh/router-acl.json5")).unwrap_or_else(|e| panic!("{e}"));
                set(&mut config, "listen/endpoints", json!([endpoint(port)]));
                set(&mut config, "transport/auth/usrpwd/dictionary_file", json!(dictionary));
                config
            }
            Authentication::Certificates => {
                let mut config =
                    zenoh::Config::from_file(repo().join("deploy/zenoh/router-tls.json5")).unwrap_or_else(|e| panic!("{e}"));
                set(&mut config, "listen/endpoints", json!([format!("tls/127.0.0.1:{port}")]));
                set(&mut config, "transport/link/tls/root_ca_certificate", json!(certs.join("ca.pem")));
                set(&mut config, "transport/link/tls/listen_certificate", json!(certs.join("router.pem")));
                set(&mut config, "transport/link/tls/listen_private_key", json!(certs.join("router.key")));
                config
            }
        };
        let (router, port) = open_listening("open the router", config_for).await;
        Self { authentication, cell: CellId::new(name).unwrap_or_else(|e| panic!("{e}")), port, dir, router }
    }

    /// The session options of a node logged in as `role` (for `Logins`).
    pub fn login_args(&self, role: &str) -> ZenohArgs {
        let mut args = ZenohArgs::loopback(self.cell.clone(), Mode::Client, vec![], vec![endpoint(self.port)]);
        args.zenoh_user = Some(role.into());
        args.zenoh_password = Some(password(role));
        args
    }

    /// A client session of `role`: logged in with its user name, or presenting its
    /// certificate.
    pub async fn session(&self, role: &str) -> zenoh::Session {
        let config = match self.authentication {
            Authentication::Logins => self.login_args(role).zenoh_config().unwrap_or_else(|e| panic!("{e}")),
            Authentication::Certificates => {
                let certs = self.certs();
                tls_client(self.port, &certs, Some((&certs, role)))
            }
        };
        within("open a client", zenoh::open(config)).await.unwrap_or_else(|e| panic!("{role}: {e}"))
    }

    /// The folder of the lab CA and role certificates (`Certificates` only).
    pub fn certs(&self) -> PathBuf {
        self.dir.join("tls")
    }

    pub async fn stop(self) {
        let _ = within("close the router", self.router.close()).await;
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
