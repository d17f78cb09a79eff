"""The status bus (Eclipse Zenoh): sessions and routers, message schemas, authentication."""
