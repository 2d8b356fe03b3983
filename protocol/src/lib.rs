//! Wire protocol between the master and slave stations.
