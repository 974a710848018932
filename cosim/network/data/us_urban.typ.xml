<!-- US urban defaults for OSM ways that carry no maxspeed / lanes tag.
     Loaded after SUMO's osmNetconvert.typ.xml, whose values it overrides.
     Speeds are common US urban posted limits: motorway 65 mph, trunk 50 mph,
     primary 40 mph, secondary 35 mph, tertiary 30 mph, local 25 mph. -->
<types>
    <type id="highway.motorway"       numLanes="2" speed="29.06"/>
    <type id="highway.motorway_link"  numLanes="1" speed="15.65"/>
    <type id="highway.trunk"          numLanes="2" speed="22.35"/>
    <type id="highway.trunk_link"     numLanes="1" speed="15.65"/>
    <type id="highway.primary"        numLanes="2" speed="17.88"/>
    <type id="highway.primary_link"   numLanes="1" speed="13.41"/>
    <type id="highway.secondary"      numLanes="1" speed="15.65"/>
    <type id="highway.secondary_link" numLanes="1" speed="13.41"/>
    <type id="highway.tertiary"       numLanes="1" speed="13.41"/>
    <type id="highway.tertiary_link"  numLanes="1" speed="11.18"/>
    <type id="highway.unclassified"   numLanes="1" speed="11.18"/>
    <type id="highway.residential"    numLanes="1" speed="11.18"/>
    <type id="highway.living_street"  numLanes="1" speed="4.47"/>
</types>
