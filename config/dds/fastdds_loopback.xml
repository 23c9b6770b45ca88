<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile the race launcher and the nodes use when the user set no DDS options of
     their own (nodes/rosenv.py; ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT so rmw leaves
     discovery to this profile): every transport on the loopback interface (UDPv4 bound to
     127.0.0.1 only) plus shared memory, discovery by unicast to 127.0.0.1 (no multicast), so
     no socket is bound on 0.0.0.0 or on a network address. Peers that use plain
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST still discover these nodes.
     See docs/reliability.md (threat model). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
    <transport_descriptors>
        <transport_descriptor>
            <transport_id>fe_loopback_udp</transport_id>
            <type>UDPv4</type>
            <maxInitialPeersRange>32</maxInitialPeersRange>
            <interfaceWhiteList>
                <address>127.0.0.1</address>
            </interfaceWhiteList>
        </transport_descriptor>
        <transport_descriptor>
            <transport_id>fe_shm</transport_id>
            <type>SHM</type>
        </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="fe_strategy_loopback" is_default_profile="true">
        <rtps>
            <builtin>
                <metatrafficUnicastLocatorList>
                    <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
                </metatrafficUnicastLocatorList>
                <initialPeersList>
                    <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
                </initialPeersList>
            </builtin>
            <defaultUnicastLocatorList>
                <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
            </defaultUnicastLocatorList>
            <userTransports>
                <transport_id>fe_shm</transport_id>
                <transport_id>fe_loopback_udp</transport_id>
            </userTransports>
            <useBuiltinTransports>false</useBuiltinTransports>
        </rtps>
    </participant>
</profiles>
