//! The plant and controller ends of one service prefix, inside one test process (`mod common;`
//! in each test that needs it).

use reach_ipc::iceoryx2::config::Config;
use reach_ipc::iceoryx2::node::Node;
use reach_ipc::transport::{self, Names, Services, Svc};

/// A plant node and a controller node with their services under one prefix. Open the ports
/// from `plant` and `controller`; drop them, then call [`Pair::close`].
pub struct Pair {
    pub cfg: Config,
    pub plant: Services,
    pub controller: Services,
    nodes: (Node<Svc>, Node<Svc>),
}

impl Pair {
    pub fn open(prefix: &str) -> Pair {
        let cfg = transport::config(prefix, None).unwrap();
        let (node_p, _) = transport::open_node("test-plant", &cfg).unwrap();
        let (node_c, _) = transport::open_node("test-controller", &cfg).unwrap();
        let plant = Services::open(&node_p, Names::new(prefix).unwrap()).unwrap();
        let controller = Services::open(&node_c, Names::new(prefix).unwrap()).unwrap();
        Pair {
            cfg,
            plant,
            controller,
            nodes: (node_p, node_c),
        }
    }

    /// Drops the services and the nodes, then releases the domain: nothing of the prefix is
    /// left in /dev/shm.
    pub fn close(self) {
        let Pair {
            cfg,
            plant,
            controller,
            nodes,
        } = self;
        drop((plant, controller));
        drop(nodes);
        transport::release_domain(&cfg);
    }
}
